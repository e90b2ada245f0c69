"""Shared fixtures: strict numerics and runs that several tests read (each simulated once)."""

from __future__ import annotations

import os

import jax
import pytest

# the CLI's persistent compilation cache stays off in tests (no writes to the user's home);
# tests/test_cli.py checks the switch itself
os.environ.setdefault("EFFCOMPARE_CACHE", "0")

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "raise")


@pytest.fixture(scope="session")
def dc_pump():
    from effcompare.architectures.registry import resolve_architecture

    return resolve_architecture("dc_pump")


@pytest.fixture(scope="session")
def run_case():
    """run_case(arch, cycle, solver=None, **sets) -> (summary row, timeseries frame, raw), cached.

    ``solver``: a dict of SolverOptions fields (default: the default solver)."""
    from effcompare import study
    from effcompare.simulate import SolverOptions

    cache = {}

    def _run(arch, cycle, solver=None, **sets):
        key = (arch, cycle, tuple(sorted((solver or {}).items())), tuple(sorted(sets.items())))
        if key not in cache:
            case = study.resolve_case(arch, cycle, {k.replace("__", "."): v for k, v in sets.items()})
            cache[key] = study.simulate_case(case, SolverOptions(**(solver or {})))
        return cache[key]

    return _run
