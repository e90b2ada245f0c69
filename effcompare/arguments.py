"""The Python API's arguments as the command line checks them: solver options from a mapping,
cycle weights, grids with units, and a label for an argument given as an object."""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterable, Mapping
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .options import SolverOptions


def solver_settings(solver: str | None = None, dt: float | None = None, rtol: float | None = None,
                    output_interval: float | None = None, record: bool = True) -> SolverOptions:
    """SolverOptions from the command line's ``--solver``, ``--dt``, ``--rtol`` (also the atol of
    the scaled state) and ``--output-interval``, checked as there (the defaults where None)."""
    from .errors import InputError
    from .options import SolverOptions

    d = SolverOptions()
    method = solver or d.method
    for key, v in (("--dt", dt), ("--rtol", rtol)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"{key} {v!r} is not allowed: it must be a positive number", key=key)
    if rtol is not None and rtol >= 0.1:
        raise InputError(f"--rtol {rtol!r} is not allowed: it must be below 0.1 (1e-3 is the default)", key="--rtol")
    interval = output_interval
    if interval is not None and not (math.isfinite(interval) and 1e-4 <= interval <= 60.0):
        raise InputError(f"--output-interval {interval!r} is not allowed: it must be a time in seconds from 1e-4 to 60 "
                         "(0.01 is the default)", key="--output-interval")
    return SolverOptions(
        dt=d.dt if dt is None else float(dt),
        output_interval=d.output_interval if interval is None else float(interval),
        record=record,
        method=method,
        rtol=d.rtol if rtol is None else float(rtol),
        atol=d.atol if rtol is None else float(rtol),
    )


def _options(options: SolverOptions | Mapping[str, Any] | None, record: bool = True) -> SolverOptions:
    """SolverOptions from None (the defaults), a SolverOptions, or a mapping of the command line's
    ``solver``, ``rtol``, ``dt`` (checked as there) and any other SolverOptions field."""
    from .errors import InputError
    from .options import SolverOptions

    if isinstance(options, SolverOptions):
        return dataclasses.replace(options, record=record)
    given = dict(options or {})
    if "method" in given:
        given.setdefault("solver", given.pop("method"))
    cli = {k: given.pop(k) for k in ("solver", "rtol", "dt") if k in given}
    if cli.get("solver") not in (None, "adaptive", "fixed"):
        raise InputError(f"solver {cli['solver']!r} is not one of adaptive, fixed", key="solver")
    fields = {f.name for f in dataclasses.fields(SolverOptions)} - {"record"}
    unknown = [k for k in given if k not in fields]
    if unknown:
        raise InputError(f"option '{unknown[0]}' is not a solver option ({', '.join(sorted(fields | {'solver'}))})",
                         key=unknown[0])
    base = solver_settings(**cli, record=record)
    return dataclasses.replace(base, **given)


def _weight_items(weights: Mapping[str, float] | Iterable[str] | None) -> list[str] | None:
    """{cycle: share} as the command line's ``CYCLE=SHARE`` items (the same checks and messages)."""
    if weights is None:
        return None
    if isinstance(weights, Mapping):
        return [f"{k}={float(v)!r}" if isinstance(v, (int, float)) else f"{k}={v}" for k, v in weights.items()]
    return [str(w) for w in weights]


def _ref_label(ref) -> str:
    return os.fspath(ref) if isinstance(ref, (str, os.PathLike)) else f"<{type(ref).__name__}>"


def _grid_axes(grid: Mapping[str, Any], ps) -> dict:
    """{PATH: values or (start, stop, num)} -> {PATH: internal SI values}, checked as ``--grid``.

    A tuple whose third item is a whole number is (start, stop, num); any other sequence lists the
    values. A value is a string with a unit (``"14 cm^3/rev"``) or a number in SI as sweep.csv
    has it (displacements in m^3/rev)."""
    import numpy as np

    from .errors import InputError
    from .sizing import _is_per_rev, check_grid_path
    from .units import parse_value

    axes = {}
    for path, spec in grid.items():
        check_grid_path(ps, path, "grid")
        p = ps.params[path]

        def si(v, path=path, p=p):
            if isinstance(v, str):
                return parse_value(v, p.unit, where="grid", key=path)
            x = float(v)
            return x / (2 * math.pi) if _is_per_rev(p.unit) else x

        if isinstance(spec, (str, bytes)) or not isinstance(spec, Iterable):
            spec = [spec]
        spec = list(spec) if not isinstance(spec, tuple) else spec
        if (
            isinstance(spec, tuple)
            and len(spec) == 3
            and isinstance(spec[2], (int, np.integer))
            and not isinstance(spec[2], bool)
        ):
            if spec[2] < 1:
                raise InputError(f"grid '{path}': num {spec[2]} must be a whole number >= 1", file="grid", key=path)
            values = np.linspace(si(spec[0]), si(spec[1]), int(spec[2]))
        else:
            values = np.array([si(v) for v in spec], dtype=float)
        if values.size == 0:
            raise InputError(f"grid '{path}': no values", file="grid", key=path)
        for v in values:
            p.check(float(v), where="grid")
        axes[path] = values
    if not axes:
        raise InputError("grid: no parameter to sweep", file="grid")
    return axes
