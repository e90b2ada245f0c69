"""Reverse-mode derivatives of an adaptive run: the recorded steps replayed (a discrete adjoint).

``record_steps(arch, mech, options, p, cyc)`` runs and records the steps, ``fuel_gradient(...,
record)`` -> the machine fuel of that run [kg] and its derivative with respect to every leaf of
the parameter tree ``p``, in one backward pass.

Two programs per architecture, mechanics and options:

1. The record. The adaptive run (``integrator.simulate`` with ``step_record``) as every run takes
   its steps, writing each accepted step's length and end time into a buffer of static capacity
   (``RECORD_CAPACITY``). A run with more accepted steps than the capacity is detected from its
   step count and run again with the next power of two above it: the record is never cut short.
2. The replay. The same initial state and the same scheme's step (``simulate``'s ``replay``
   hook: the one step function of the run, with LAPACK's pivoted LU, which has reverse mode;
   the batch-vectorised elimination is a ``custom_vmap`` without it) applied along the recorded
   steps in a ``jax.lax.scan`` of a power-of-two length (``replay_length``), each step under ``jax.checkpoint`` (the
   backward pass recomputes a step's internals from its starting state: the memory is one state
   per step), the padding past the last step (h = 0) skipped by a ``lax.cond`` so that it is an
   exact no-op. ``jax.value_and_grad`` of the final fuel integral gives every parameter's
   derivative at once.

The derivative is that of the discrete run along its own step sequence, the steps held fixed:
the derivative that ``jax.jvp`` through ``simulate`` computes (its step controller's next step is
under ``stop_gradient``, and a rejected attempt leaves the state unchanged), so the two agree to
rounding (tests/test_adjoint.py). The time of each step is a constant of the parameters in both:
a step's length is the controller's (no derivative) or the distance to a sample or cycle row
(the cycle's, not a parameter).
"""

from __future__ import annotations

import functools
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from .architectures import Architecture
    from .lookup import CycleArrays
    from .mechanics import Mechanics
    from .options import SolverOptions
    from .paramtree import ParamTree

# accepted steps the record holds at first: 4x the most of the default study's runs at their
# sized designs (valve_hydrostatic short_loading: about 4,000); a run that needs more is run again
# with the next power of two above its count
RECORD_CAPACITY = 16384
REPLAY_MIN = 256  # the shortest replay (a power of two)


def replay_options(options: SolverOptions) -> SolverOptions:
    """``options`` for the record and the replay: no time series, LAPACK's LU (reverse mode
    through the linear solves)."""
    import dataclasses

    return dataclasses.replace(options, record=False, linear_solver="lapack")


@functools.lru_cache(maxsize=16)
def _record_program(
    arch: Architecture, mech: Mechanics, options: SolverOptions, capacity: int, n_out: int = 1, per: int = 1
) -> Any:
    from .integrator import simulate
    from .params import tracing
    from .solver import jit

    def fn(p, cyc):
        with tracing():
            out = simulate(arch, mech, options, n_out, per, p, cyc, step_record=capacity)
        return {
            "fuel": out["integrals"]["fuel_machine"],
            "finite": out["finite"],
            "steps": out["solver"]["steps"],
            "stalled": out["solver"]["stalled"],
            **({"h": out["step_record"]["h"], "t": out["step_record"]["t"]} if "step_record" in out else {}),
        }

    return jit(fn)


def _replay(step, z0, m, hs, ts):
    """The state after the recorded steps (h, t) from z0; a step of h = 0 leaves it as it is."""

    @jax.checkpoint
    def one(z, ht):
        h, t = ht

        def take(z):
            return step(z, h)[0].at[m].set(t)

        return jax.lax.cond(h > 0.0, take, lambda z: z, z), None

    z_end, _ = jax.lax.scan(one, z0, (hs, ts))
    return z_end


@functools.lru_cache(maxsize=16)
def _gradient_program(arch: Architecture, mech: Mechanics, options: SolverOptions) -> Any:
    from .integrator import simulate
    from .params import tracing
    from .solver import jit

    def fn(p, cyc, hs, ts):
        def fuel(q):
            with tracing():
                out = simulate(arch, mech, options, 1, 1, q, cyc,
                               replay=lambda step, z0, m: _replay(step, z0, m, hs, ts))
            return out["integrals"]["fuel_machine"]

        return jax.value_and_grad(fuel)(p)

    return jit(fn)


def replay_length(steps: int) -> int:
    """The replay's scan length for a run of ``steps`` accepted steps: the next power of two, at
    least ``REPLAY_MIN`` (runs of similar length share the compiled replay; a padding step costs
    a fraction of a millisecond, so the buffer's ``RECORD_CAPACITY`` would cost seconds)."""
    return max(REPLAY_MIN, 1 << max(int(steps) - 1, 0).bit_length())


def record_steps(
    arch: Architecture, mech: Mechanics, options: SolverOptions, p: ParamTree, cyc: CycleArrays,
    capacity: int = RECORD_CAPACITY,
) -> dict[str, Any]:
    """The adaptive run of ``p`` on ``cyc``: its machine fuel [kg] (``fuel``), whether it finished
    (``ok``), its accepted steps (``steps``) and their lengths ``h`` [s] and end times ``t`` [s]
    (numpy arrays of length ``steps``). A record that the run overflows is taken again with the
    next power of two above the run's step count as capacity. The fixed step (``method="fixed"``):
    its ``n_out * per`` steps of equal length (the time of step k is k h in the replay, the run's
    t + h to rounding)."""
    opts = replay_options(options)
    if opts.method == "fixed":  # the steps are known: n of duration / n each (solver.program_grid)
        from .solver import program_grid

        duration = float(cyc.duration)
        n_out, per = program_grid(opts, duration)
        res = jax.tree_util.tree_map(np.asarray, _record_program(arch, mech, opts, 0, n_out, per)(p, cyc))
        n = n_out * per
        return {"fuel": float(res["fuel"]), "ok": bool(res["finite"]), "steps": n,
                "h": np.full(n, duration / n), "t": duration / n * np.arange(1, n + 1)}
    while True:
        res = jax.tree_util.tree_map(np.asarray, _record_program(arch, mech, opts, int(capacity))(p, cyc))
        steps = int(res["steps"])
        if steps <= capacity:
            break
        capacity = 1 << (steps - 1).bit_length()
    return {"fuel": float(res["fuel"]), "ok": bool(res["finite"]) and not bool(res["stalled"]), "steps": steps,
            "h": res["h"][:steps], "t": res["t"][:steps]}


def _padded(rec: Mapping[str, Any], length: int) -> tuple[jax.Array, jax.Array]:
    """The record's steps padded with h = 0 (no-ops) to ``length``."""
    n = int(rec["steps"])
    if length < n:
        raise ValueError(f"a replay of {length} steps cannot hold a run of {n}")
    pad = np.zeros(length - n)
    return jnp.asarray(np.concatenate([rec["h"], pad])), jnp.asarray(np.concatenate([rec["t"], pad]))


def fuel_gradient(
    arch: Architecture, mech: Mechanics, options: SolverOptions, p: ParamTree, cyc: CycleArrays,
    rec: Mapping[str, Any], length: int | None = None,
) -> tuple[float, ParamTree]:
    """(machine fuel [kg], its gradient with respect to every leaf of ``p`` [kg per SI unit]) of
    the run recorded in ``rec`` (``record_steps`` of the same ``p`` and ``cyc``), by reverse mode
    along its steps (module docstring), in a replay of ``length`` steps (default
    ``replay_length``). ``p``'s leaves must be floating point. The fuel is the replay's, the
    recorded run's to rounding."""
    opts = replay_options(options)
    hs, ts = _padded(rec, replay_length(rec["steps"]) if length is None else length)
    value, grad = _gradient_program(arch, mech, opts)(p, cyc, hs, ts)
    return float(value), jax.tree_util.tree_map(np.asarray, grad)


@functools.lru_cache(maxsize=4)
def _tangent_program(arch: Architecture, mech: Mechanics, options: SolverOptions) -> Any:
    from .integrator import simulate
    from .params import tracing
    from .solver import jit

    def fn(p, dp, cyc, hs, ts):
        def fuel(q):
            with tracing():
                out = simulate(arch, mech, options, 1, 1, q, cyc,
                               replay=lambda step, z0, m: _replay(step, z0, m, hs, ts))
            return out["integrals"]["fuel_machine"]

        return jax.vmap(lambda d: jax.jvp(fuel, (p,), (d,))[1])(dp)

    return jit(fn)


def fuel_tangents(
    arch: Architecture, mech: Mechanics, options: SolverOptions, p: ParamTree, dp: ParamTree, cyc: CycleArrays,
    rec: Mapping[str, Any],
) -> np.ndarray:
    """Forward mode along the same recorded steps: the machine fuel's derivative [kg] along each
    of a batch of tangents ``dp`` (``p``'s tree, each leaf with a leading tangent axis), the check
    of ``fuel_gradient``'s reverse pass (the same derivative to rounding)."""
    opts = replay_options(options)
    hs, ts = _padded(rec, replay_length(rec["steps"]))
    return np.asarray(_tangent_program(arch, mech, opts)(p, dp, cyc, hs, ts))
