"""Sizing: vectorised design sweeps over a grid, feasibility per variant, the best design.

``effcompare size -a ARCH -c CYCLE [-c CYCLE]... --grid PATH=START:STOP:NUM [--grid ...]``

The grid is the product of its axes. Variants run in chunks of ``--chunk`` through one vmapped,
jit-compiled call per chunk (the last chunk is padded to the same size, so one compilation
serves the sweep); only scalars come back (no time series), so memory is bounded by the chunk.
Each finished chunk is written at once to the sweep's state folder ``.DIR.partial/DIR/chunks/``
beside ``DIR`` (the finished sweep moves into place whole as ``DIR``, ``DIR/chunks/`` with it;
see effcompare/rundir.py): an interrupted sweep, rerun with the
same ``-o DIR``, resumes from its finished chunks, but only from those whose inputs are all
unchanged: the chunk's name carries a digest of every input's content (parameter files with
their includes and data files, the cycle's content, its file and a log's mapping file), every
option that changes its rows (the grid, ``--set``, the solver settings, the chunk size) and the
code (effcompare's version and a hash of its sources, and the architecture class's source
file); ``chunks/fingerprint.json`` holds the parts, so that a rerun says in one line what changed
before it recomputes. The cycle weights are not part of it: chunks hold each cycle's own rows,
and the weights are applied when they are combined, on every run. A variant that diverges is
``failed`` and every other row is kept. With ``--scheduler ADDRESS`` the chunks are tasks on a
Dask distributed cluster (each task vmaps its chunk); without it, on ``--workers`` local
processes (default: one per available core, at most one per chunk).

With several cycles a design must satisfy every one; energies and fuel are weighted by each
cycle's share of a working hour (``--weight CYCLE=SHARE``; equal shares by default) and
``sweep.csv`` reports them per working hour of that mix (``duration_s`` = 3600).

Feasibility, the ``margin`` and ``limit`` columns, the recommended design's margin and the
constraint of ``--refine`` all come from the architecture's declared limits
(``Architecture.all_limits``, see ``limits.py``); nothing here names an architecture's
parameters. Without ``--grid`` the grid is the architecture's declared sizing axes
(``Architecture.sizing_axes``) around its parameter file's values.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import sys
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from .errors import InputError
from .units import parse_value
from .workers import available_cores, spawn_pool, workers  # noqa: F401  (available_cores: sizing's public name)

if TYPE_CHECKING:
    from .architectures import Architecture
    from .cycles import Cycle
    from .params import ParamSet

STATUS_ORDER = {"ok": 0, "infeasible": 1, "failed": 2}


def check_grid_path(ps: ParamSet, path: str, where: str) -> None:
    """InputError naming ``where`` (``--grid`` or the API's ``grid``) when ``path`` is not a numeric
    parameter of the architecture, with the nearest names."""
    if path not in ps.params:
        from .params import _suggest

        raise InputError(
            f"key '{path}': no such numeric parameter for architecture '{ps.architecture}'"
            f"{_suggest(path, ps.params)}",
            file=where,
            key=path,
        )


def parse_grid(items: Iterable[str], ps: ParamSet) -> dict[str, np.ndarray]:
    axes = {}
    for item in items:
        if "=" not in item:
            raise InputError(f"--grid '{item}' is not of the form PATH=START:STOP:NUM", key="--grid")
        path, spec = (s.strip() for s in item.split("=", 1))
        check_grid_path(ps, path, "--grid")
        parts = spec.split(":")
        if len(parts) != 3:
            raise InputError(f"--grid '{item}': expected START:STOP:NUM, got '{spec}'", file="--grid", key=path)
        p = ps.params[path]
        start = parse_value(parts[0], p.unit, where="--grid", key=path)
        stop = parse_value(parts[1], p.unit, where="--grid", key=path)
        try:
            num = int(parts[2])
        except ValueError:
            num = 0
        if num < 1:
            raise InputError(f"--grid '{item}': NUM '{parts[2]}' must be a whole number >= 1", file="--grid", key=path)
        values = np.linspace(start, stop, num)
        for v in values:
            p.check(float(v), where="--grid")
        axes[path] = values
    return axes


def grid_points(axes: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    mesh = list(itertools.product(*axes.values()))
    return {k: np.array([m[i] for m in mesh]) for i, k in enumerate(axes)}


def contract_si(path: str, value: float, ps: ParamSet) -> float:
    """SI value for sweep.csv: displacements per revolution (m^3/rev), others SI base."""
    unit = ps.params[path].unit
    return value * 2 * math.pi if _is_per_rev(unit) else value


def _is_per_rev(unit: str) -> bool:
    return "/rev" in unit.replace(" ", "")


def display(path: str, contract_value: float, ps: ParamSet) -> str:
    """'22 cm^3/rev' from a sweep.csv value (contract SI)."""
    from .units import from_si

    unit = ps.params[path].unit
    internal = contract_value / (2 * math.pi) if _is_per_rev(unit) else contract_value
    return f"{from_si(internal, unit):.4g} {unit}"


def run_chunk(
    arch_ref: str, sets: dict, cycle_ref: str, points: dict, solver: dict, chunk_size: int
) -> list[dict]:
    """Simulate one chunk of variants on one cycle (a task: rebuilds everything from names)."""
    from . import cases as study
    from .params import broadcast_batch
    from .solver import SolverOptions, run

    case = study.resolve_case(arch_ref, cycle_ref, sets)
    n = len(next(iter(points.values())))
    padded = {k: np.concatenate([v, np.repeat(v[-1:], chunk_size - n)]) for k, v in points.items()}
    batch, _ = broadcast_batch(case.paramset.tree(), padded)
    out = run(case.arch, case.mechanics, batch, case.cycle, SolverOptions(**{**solver, "record": False}), batched=True)
    return study.summarize_batch(case, out, points, n)  # the chunk's rows at once, no parameter set per variant


def _combine(per_cycle: dict[str, list[dict]], weights: dict[str, float], n: int) -> list[dict]:
    """One row per variant: worst status over the cycles; energies per working hour of the mix.

    Peaks are the largest over the cycles (the torque margin and the smallest step the smallest),
    the whole machine's litres per hour the weighted mean of the cycles' rates, the solver counts
    the sum over one run of each cycle; the other columns come from the worst cycle's row."""
    from .cases import EXTRA_COLUMNS, SUMMARY_COLUMNS

    cycles = list(per_cycle)
    if len(cycles) == 1:
        return per_cycle[cycles[0]]
    from .cases import ENGINE_ENERGY_COLUMNS

    additive = [c for c in SUMMARY_COLUMNS if c.endswith("_J") or c in ("fuel_g", "fuel_L", "machine_fuel_g")]
    additive += list(ENGINE_ENERGY_COLUMNS)
    out = []
    for i in range(n):
        rows = [per_cycle[c][i] for c in cycles]
        worst = max(rows, key=lambda r: STATUS_ORDER[r["status"]])
        row = {k: worst[k] for k in SUMMARY_COLUMNS + EXTRA_COLUMNS}
        row["cycle"] = "+".join(cycles)
        row["status"] = worst["status"]
        row["reason"] = "; ".join(f"{c}: {r['reason']}" for c, r in zip(cycles, rows, strict=False) if r["reason"])
        row["duration_s"] = 3600.0
        for k in additive:
            row[k] = sum(weights[c] * 3600.0 / r["duration_s"] * r[k] for c, r in zip(cycles, rows, strict=False))
        row["tracking_max_deg"] = max(r["tracking_max_deg"] for r in rows)
        row["tracking_rms_deg"] = math.sqrt(
            sum(weights[c] * r["tracking_rms_deg"] ** 2 for c, r in zip(cycles, rows, strict=False))
        )
        for k, f in (("peak_pressure_bar", max), ("peak_shaft_power_W", max), ("min_low_pressure_bar", min)):
            vals = [r[k] for r in rows if not (isinstance(r[k], float) and math.isnan(r[k]))]
            row[k] = f(vals) if vals else float("nan")
        for k, f in (
            ("peak_motor_current_A", max),
            ("peak_bus_power_W", max),
            ("engine_overload_Nm", max),
            ("peak_motor_voltage_V", max),
            ("engine_torque_margin_Nm", min),
            ("engine_droop_max_pct", max),
            ("engine_speed_min_rpm", min),
            ("solver_min_step_s", min),
        ):
            vals = [r[k] for r in rows if k in r and not (isinstance(r[k], float) and math.isnan(r[k]))]
            row[k] = f(vals) if vals else float("nan")
        for k in ("solver_steps", "solver_rejected_steps", "solver_lu_rejections"):  # one run of each cycle
            row[k] = sum(r[k] for r in rows)
        # litres per hour of the mix: the cycles' rates weighted by their shares of the hour
        row["machine_fuel_L_per_h"] = sum(
            weights[c] * r["machine_fuel_L_per_h"] for c, r in zip(cycles, rows, strict=False)
        )
        row["steering_efficiency"] = (
            row["actuator_work_J"] / row["shaft_energy_J"] if row["shaft_energy_J"] else float("nan")
        )
        row["balance_residual_rel"] = max(abs(r["balance_residual_rel"]) for r in rows)
        row["fuel_L_per_h"] = row["fuel_L"]
        out.append(row)
    return out


def margins(
    frame: pd.DataFrame, arch: Architecture, ps: ParamSet, points: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Each variant's margin and the limit it is measured against (``limits.batch_margins`` over
    the rows of ``frame``, thresholds moving with swept parameters; NaN and '' for failed rows)."""
    from .limits import batch_margins, smallest

    m, names = batch_margins(arch.all_limits, frame, ps, points)
    best, label = smallest(m, names)
    failed = (frame.status == "failed").to_numpy()
    return np.where(failed, np.nan, best), np.where(failed, "", label)


def default_grid(arch: Architecture, ps: ParamSet) -> list[str]:
    """``--grid`` items from the architecture's declared sizing axes, around the file's values."""
    from .units import from_si

    items = []
    for ax in arch.sizing_axes:
        p = ps.params[ax.path]
        lo, hi = (from_si(p.value_si * f, p.unit) for f in (ax.low, ax.high))
        items.append(f"{ax.path}={lo:.6g}:{hi:.6g}:{ax.num}")
    return items


def code_fingerprint() -> dict:
    """effcompare's version and a sha256 over its source files (what a resumed chunk was made by)."""
    global _CODE
    if _CODE is None:
        from . import __version__

        root = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
        _CODE = {"version": __version__, "sources_sha256": h.hexdigest()}
    return dict(_CODE)


_CODE: dict[str, str] | None = None


def _file_sha(path) -> str:
    from .params import sha256

    try:
        return sha256(Path(path))
    except OSError:
        return "missing"


def architecture_fingerprint(arch_ref: str, arch: Architecture, ps: ParamSet, sets: dict) -> dict:
    """The architecture's inputs: its parameter files with their includes, the data files they
    name, the ``--set`` overrides and the class's source file (a plug-in lives outside effcompare)."""
    import inspect

    files = {str(src): _file_sha(src) for src in ps.sources}
    files.update({str(f.file): _file_sha(f.file) for f in ps.files.values()})
    cls = type(arch)
    try:
        cls_file = inspect.getsourcefile(cls)
    except TypeError:
        cls_file = None
    return {
        "reference": arch_ref,
        "class": f"{cls.__module__}.{cls.__qualname__}",
        "class_source_sha256": _file_sha(cls_file) if cls_file else "",
        "files": files,
        "sets": dict(sets),
    }


def cycle_fingerprint(ref: str, cycle: Cycle) -> dict:
    """A cycle's inputs: the content the simulation sees (every column, the name, the mechanics,
    the header), the file it came from and, for a log, its mapping file."""
    h = hashlib.sha256()
    for a in (
        cycle.time,
        cycle.articulation_cmd,
        cycle.speed,
        cycle.engine_speed,
        cycle.base_torque,
        cycle.tire_friction,
    ):
        h.update(np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes())
    h.update(
        json.dumps(
            {"name": cycle.name, "mechanics": cycle.mechanics, "header": dict(cycle.header)},
            sort_keys=True,
            default=str,
        ).encode()
    )
    files = {}
    if cycle.path is not None:
        files[str(cycle.path)] = _file_sha(cycle.path)
    if "::" in ref or ref.lower().endswith(".toml"):
        mapping = Path(ref.rpartition("::")[2] if "::" in ref else ref).resolve()
        files[str(mapping)] = _file_sha(mapping)
    return {"reference": ref, "files": files, "content_sha256": h.hexdigest()}


def _chunk_digest(fp: dict, cycle: str) -> str:
    key = {k: fp[k] for k in ("code", "architecture", "options")}
    key["cycle"] = fp["cycles"][cycle]
    return hashlib.sha256(json.dumps(key, sort_keys=True, default=str).encode()).hexdigest()[:16]


def _short(h: str) -> str:
    return h[:12] if isinstance(h, str) else str(h)


def what_changed(old: dict, new: dict) -> list[str]:
    """The inputs that differ between two fingerprints, each in a few words."""
    out = []
    if old.get("code") != new.get("code"):
        o, n = old.get("code") or {}, new.get("code") or {}
        out.append(
            f"effcompare's code (version {o.get('version')} -> {n.get('version')}, sources sha256 "
            f"{_short(o.get('sources_sha256', '?'))} -> {_short(n.get('sources_sha256', '?'))})"
        )
    oa, na = old.get("architecture") or {}, new.get("architecture") or {}

    def files(o, n, what):
        for path in sorted(set(o) | set(n)):
            if path not in o:
                out.append(f"{what} {path} (new)")
            elif path not in n:
                out.append(f"{what} {path} (no longer used)")
            elif o[path] != n[path]:
                out.append(f"{what} {path} (sha256 {_short(o[path])} -> {_short(n[path])})")

    if oa.get("reference") != na.get("reference") or oa.get("class") != na.get("class"):
        out.append(f"the architecture ({oa.get('reference')} -> {na.get('reference')})")
    elif oa.get("class_source_sha256") != na.get("class_source_sha256"):
        out.append(f"the source of architecture class {na.get('class')}")
    files(oa.get("files", {}), na.get("files", {}), "parameter or data file")
    if oa.get("sets") != na.get("sets"):
        out.append(f"--set ({oa.get('sets')} -> {na.get('sets')})")
    oo, no = old.get("options") or {}, new.get("options") or {}
    for k, label in (("grid", "--grid"), ("solver", "the solver settings"), ("chunk", "--chunk")):
        if oo.get(k) != no.get(k):
            out.append(label)
    oc, nc = old.get("cycles") or {}, new.get("cycles") or {}
    for name in nc:
        if name in oc and oc[name] != nc[name]:
            before = len(out)
            files(oc[name].get("files", {}), nc[name].get("files", {}), f"cycle '{name}': file")
            if len(out) == before:
                out.append(f"cycle '{name}' (its content)")
    return out


def _reference(ref) -> str:
    """A reference as text for the fingerprint and the rows: names and paths as given; an object
    (a parameter set, a cycle) by its name and a digest of its content."""
    if isinstance(ref, (str, os.PathLike)):
        return str(ref)
    ps = getattr(ref, "paramset", ref)
    if hasattr(ps, "resolved_si"):
        text = json.dumps(ps.resolved_si(), sort_keys=True, default=str)
        return f"<parameters {ps.name} {hashlib.sha256(text.encode()).hexdigest()[:12]}>"
    return f"<{type(ref).__name__} {getattr(ref, 'name', '')}>"


MAX_VARIANTS = 1_000_000  # the largest grid size runs without --max-variants


# the sweep's measured rate: dc_pump on static_loading (11.2 s), 2.4 ms per variant in batches of
# 1024 on 2 CPU cores (benchmarks/README.md), i.e. about 2.2e-4 s per variant and simulated second
SECONDS_PER_VARIANT_SECOND = 2.4e-3 / 11.2


def _check_counts(axes: dict, chunk: object, max_variants: object, cycle_seconds: float | None = None) -> None:
    """InputError for a --chunk below 1 or a grid of more than ``max_variants`` variants (its size
    is the product of the axes' points, counted before anything is built or run; with
    ``cycle_seconds``, the cycles' total duration, the message gives the time it would take at
    ``SECONDS_PER_VARIANT_SECOND``)."""
    if isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk < 1:
        raise InputError(f"--chunk {chunk!r} is not allowed: it must be a whole number >= 1", key="--chunk")
    if isinstance(max_variants, bool) or not isinstance(max_variants, (int, np.integer)) or max_variants < 1:
        raise InputError(f"--max-variants {max_variants!r} is not allowed: it must be a whole number >= 1",
                         key="--max-variants")
    n = math.prod(len(v) for v in axes.values())
    if n > max_variants:
        shape = " x ".join(f"{len(v)} {k}" for k, v in axes.items())
        took = ""
        if cycle_seconds:
            t = n * cycle_seconds * SECONDS_PER_VARIANT_SECOND
            when = f"{t / 3600:.3g} h" if t >= 3600 else f"{t:.3g} s"
            took = (f" (about {when} at the measured {SECONDS_PER_VARIANT_SECOND * 1e3:.2g} ms per variant and "
                    f"simulated second on 2 cores, for {cycle_seconds:.4g} s of cycles)")
        raise InputError(f"the grid has {n:,} variants ({shape}), more than the bound of {max_variants:,}{took}: "
                         "give fewer points or raise --max-variants", key="--grid")


def check_scheduler(address: str, timeout_s: float = 2.5) -> None:
    """RunError unless something accepts a TCP connection at the Dask scheduler ``address``
    (``tcp://HOST:PORT``, ``tls://...`` or ``HOST:PORT``; default port 8786) within ``timeout_s``;
    other transports are left to Dask. Checked before anything runs."""
    import socket
    from urllib.parse import urlsplit

    from .errors import RunError

    text = str(address).strip()
    parts = urlsplit(text if "://" in text else "tcp://" + text)
    if parts.scheme not in ("tcp", "tls"):
        return
    try:
        host, port = parts.hostname, parts.port or 8786
    except ValueError:
        host, port = None, None
    if not host:
        raise InputError(f"--scheduler {address!r} is not an address of the form tcp://HOST:PORT", key="--scheduler")
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise RunError(f"--scheduler {address}: no Dask scheduler answers at {host}:{port} within {timeout_s:g} s "
                       f"({why})") from None


def is_sweep_folder(folder: Path) -> bool:
    """A finished sweep's folder (its chunks' state is there): a rerun with the same -o resumes it."""
    return (Path(folder) / "chunks" / "fingerprint.json").is_file()


def size(arch_ref: str | os.PathLike[str] | ParamSet | Architecture, cycle_refs: list,
         grid: Sequence[str] | Mapping[str, Sequence[float]] | None = None, sets: dict | None = None,
         weights: list | None = None, solver: dict | None = None, *, out_dir: Path | None = None,
         new_dir: bool = False, overwrite: bool = False, **options: Any) -> dict:
    """:func:`sweep` written as a run folder (effcompare.rundir), with its chunks kept for a resume.

    ``out_dir`` is checked and locked before anything runs; a folder that holds files is refused
    unless it is a sweep's (a rerun resumes it) or ``overwrite`` (replaced whole). The sweep runs
    in its state folder ``.DIR.partial`` beside ``out_dir``: finished chunks go to its chunks/ at
    once, so an interrupted sweep leaves them there (and nothing under the name ``out_dir``) and
    the same command resumes from them; the finished sweep is moved into place whole as
    ``out_dir``, its chunks/ with it. A rerun of a finished sweep reuses the chunks in ``out_dir``.
    """
    import shutil

    from . import cases as study
    from .rundir import claimed, staged

    if out_dir is None and new_dir:
        out_dir = study.new_output_dir("size")
    if out_dir is None:
        return sweep(arch_ref, cycle_refs, grid, sets, weights, solver, **options)
    out_dir = Path(out_dir)
    with claimed(out_dir, overwrite=overwrite, resumable=is_sweep_folder):
        state = out_dir.parent / f".{out_dir.name}.partial"
        if overwrite:
            shutil.rmtree(state, ignore_errors=True)
        try:
            with staged(out_dir, state, keep_on_failure=True) as stage:
                if not overwrite and (out_dir / "chunks").is_dir():
                    _carry_chunks(out_dir / "chunks", stage / "chunks")
                result = sweep(arch_ref, cycle_refs, grid, sets, weights, solver, out_dir=stage, **options)
        except BaseException:
            if state.is_dir() and not any(state.glob("*/chunks/*__*__*.json")):
                shutil.rmtree(state, ignore_errors=True)  # nothing finished: nothing to resume
            elif state.is_dir():
                print(f"effcompare: the finished chunks are kept in {state}: the same command resumes from them",
                      file=sys.stderr)
            raise
    result["out_dir"] = out_dir
    return result


def _carry_chunks(src: Path, dst: Path) -> None:
    """The finished chunks of an earlier sweep in the same folder, linked (else copied) into ``dst``."""
    import shutil

    dst.mkdir(parents=True, exist_ok=True)
    for f in src.iterdir():
        if f.is_file() and not (dst / f.name).exists():
            try:
                os.link(f, dst / f.name)
            except OSError:
                shutil.copy2(f, dst / f.name)


def sweep(
    arch_ref: str | os.PathLike[str] | ParamSet | Architecture,
    cycle_refs: Sequence[object],
    grid: Sequence[str] | Mapping[str, Sequence[float]] | None = None,
    sets: dict | None = None,
    weights: list | None = None,
    solver: dict | None = None,
    *,
    chunk: int = 256,
    n_workers: int | str | None = None,
    scheduler: str | None = None,
    refine_best: bool = False,
    out_dir: Path | None = None,
    new_dir: bool = False,
    argv: Sequence[str] | None = None,
    max_variants: int = MAX_VARIANTS,
) -> dict:
    """A design sweep: every variant of the grid on every cycle, combined over the cycles.

    ``arch_ref``: an architecture name, a parameter file, a ``ParamSet`` or an architecture;
    ``cycle_refs``: cycle names, files, logs or ``Cycle`` objects; ``grid``: ``--grid`` items
    (``PATH=START:STOP:NUM``), a mapping PATH -> values (SI, checked) or None for the
    architecture's sizing axes; ``sets``: overrides {PATH: value}; ``weights``: ``--weight``
    items (``CYCLE=SHARE``); ``solver``: SolverOptions fields (without ``record``); ``n_workers``:
    ``--workers`` (a count or "auto"); ``scheduler``: a Dask address. ``out_dir`` (or a new folder
    under results/ when ``new_dir``): the chunks go there (a rerun resumes from them) and the
    sweep's files are written there; None: the chunks go to a temporary folder and nothing is
    written (``write_sweep`` writes the result later).

    Returns {"frame": sweep.csv's rows, "detail": sweep_cycles.csv's, "summary_rows",
    "manifest", "best" (``recommend``'s, or None), "refined", "out_dir"}.
    """
    import tempfile

    from . import cases as study
    from . import programs
    from .architectures.registry import as_architecture, build
    from .cycles import as_cycle
    from .limits import describe
    from .names import file_name
    from .solver import SolverOptions

    sets = dict(sets or {})
    solver = dict(
        solver
        if solver is not None
        else {k: v for k, v in dataclasses.asdict(SolverOptions()).items() if k != "record"}
    )
    arch, ps = as_architecture(arch_ref)
    if sets:
        ps = ps.with_overrides(sets)
        arch = build(ps)
    arch_text = _reference(arch_ref)
    default_note = None  # printed once the inputs have passed their checks (an error is the one line)
    if isinstance(grid, dict):
        axes = {k: np.asarray(v, dtype=float) for k, v in grid.items()}
    else:
        grid_items = list(grid or [])
        if not grid_items:
            grid_items = default_grid(arch, ps)
            if not grid_items:
                raise InputError(
                    f"architecture '{ps.architecture}' declares no sizing axes: give --grid PATH=START:STOP:NUM",
                    key="--grid",
                )
            default_note = (f"effcompare: no --grid: the sizing axes of {ps.architecture}: "
                            f"{' '.join('--grid ' + g for g in grid_items)}")
        axes = parse_grid(grid_items, ps)
    cycles = [as_cycle(c) for c in cycle_refs]
    _check_counts(axes, chunk, max_variants, sum(c.duration for c in cycles))
    points = grid_points(axes)
    n = len(next(iter(points.values())))
    # what a task gets: names and paths as given (a worker or a Dask task reads them), objects resolved
    task_refs = [c if isinstance(c, (str, os.PathLike)) else cyc for c, cyc in zip(cycle_refs, cycles, strict=False)]
    task_arch = arch_ref if isinstance(arch_ref, (str, os.PathLike)) else ps
    names = [c.name for c in cycles]
    weights_ = {c: 1.0 / len(cycles) for c in names}
    for item in weights or []:
        if "=" not in item:
            raise InputError(f"--weight '{item}' is not of the form CYCLE=SHARE", key="--weight")
        c, w = item.split("=", 1)
        if c not in weights_:
            raise InputError(
                f"--weight '{item}': cycle '{c}' is not one of the chosen cycles {', '.join(names)}", key="--weight"
            )
        try:
            weights_[c] = float(w)
        except ValueError:
            raise InputError(f"--weight '{item}': share '{w}' is not a number", key="--weight") from None
        if not (0 <= weights_[c] and math.isfinite(weights_[c])):
            raise InputError(f"--weight '{item}': share must be a finite number >= 0", key="--weight")
    total = sum(weights_.values())
    if total <= 0:
        raise InputError("--weight: the shares add up to 0", key="--weight")
    weights_ = {k: v / total for k, v in weights_.items()}
    chunk = min(int(chunk), n)
    workers(n_workers, 1)  # a bad --workers stops here, before anything runs
    from .bounds import check_memory, estimate_sweep_bytes

    chunks = -(-n // chunk) * len(cycles)
    check_memory(estimate_sweep_bytes(n, [(c.duration, c.time.size) for c in cycles], chunk,
                                      workers(n_workers, chunks, True), remote=bool(scheduler)),
                 "give fewer grid points, a smaller --chunk or fewer --workers, or shorter cycles")
    if scheduler:
        check_scheduler(scheduler)
    if default_note:
        print(default_note, file=sys.stderr)
    if out_dir is None and new_dir:
        out_dir = study.new_output_dir("size")
    scratch = tempfile.TemporaryDirectory(prefix="effcompare-size-") if out_dir is None else None
    chunk_dir = Path(scratch.name) if scratch is not None else Path(str(out_dir)) / "chunks"
    try:
        chunk_dir.mkdir(parents=True, exist_ok=True)
        fingerprint = {
            "code": code_fingerprint(),
            "architecture": architecture_fingerprint(arch_text, arch, ps, sets),
            "options": {"grid": {k: v.tolist() for k, v in axes.items()}, "solver": solver, "chunk": chunk},
            "cycles": {
                c.name: cycle_fingerprint(_reference(ref), c) for ref, c in zip(cycle_refs, cycles, strict=False)
            },
        }
        digests = {c: _chunk_digest(fingerprint, c) for c in names}
        started = study.now_utc()
        since = programs.mark()
        tasks = []
        for cref, cname in zip(task_refs, names, strict=False):
            for k0 in range(0, n, chunk):
                f = chunk_dir / f"{digests[cname]}__{file_name(cname)}__{k0 // chunk:05d}.json"
                sub = {p: v[k0 : k0 + chunk] for p, v in points.items()}
                tasks.append((cname, cref, k0, sub, f))
        _report_resume(chunk_dir, fingerprint, tasks)
        todo = [t for t in tasks if not t[4].exists()]
        t0 = time.time()
        _execute(task_arch, arch_text, sets, todo, chunk, solver, scheduler, n_workers)
        elapsed = time.time() - t0
        per_cycle: dict[str, list] = {c: [] for c in names}
        for cname, _, _, _, f in tasks:
            per_cycle[cname].extend(json.loads(f.read_text()))
    finally:
        if scratch is not None:
            scratch.cleanup()
    rows = _combine(per_cycle, weights_, n)
    cols = list(axes)
    frame = pd.DataFrame(rows)
    for j, pth in enumerate(cols):
        frame.insert(j, pth, [contract_si(pth, v, ps) for v in points[pth]])
    frame["variant"] = np.arange(n)
    frame["margin"], frame["limit"] = margins(frame, arch, ps, points)
    detail = pd.concat(
        [pd.DataFrame(per_cycle[c]).assign(variant=np.arange(n), **{p: points[p] for p in cols}) for c in names]
    )
    if out_dir is not None:
        _write_tables(Path(out_dir), frame, detail)
    best = recommend(frame, axes, ps, arch, points)
    if best:
        best["_internal"] = {k: float(points[k][best["variant"]]) for k in axes}
    refined = None
    if best and refine_best:
        print("effcompare: gradient refinement from the best grid point ...", file=sys.stderr)
        refined = refine(task_arch, sets, axes, best, task_refs, weights_, solver)
    summary_rows = [best["row"]] if best else []
    cases = [study.Case(ps.name, arch, ps, c) for c in cycles]
    limit_paths = dict.fromkeys(p for lim in arch.all_limits for p in lim.paths)
    man = study.manifest(
        sys.argv if argv is None else argv,
        cases,
        SolverOptions(**{**solver, "record": False}),
        started,
        {
            # this process's programs (a sweep on worker processes or Dask loads or exports its own)
            "programs": programs.summary(programs.events(since)),
            "sweep": {
                "axes": {k: {"values_si": v.tolist(), "unit": ps.params[k].unit} for k, v in axes.items()},
                "variants": n,
                "chunk": chunk,
                "workers": "dask: " + str(scheduler)
                if scheduler
                else workers(n_workers, -(-n // chunk) * len(names), True),
                "weights": weights_,
                "energy_basis": "per cycle" if len(names) == 1 else "per working hour of the weighted cycle mix",
                "thresholds": {
                    k: {"value": ps.params[k].value, "unit": ps.params[k].unit} for k in limit_paths if k in ps.params
                },
                "limits": describe(arch.all_limits, ps),
                "sizing_axes": [dataclasses.asdict(a) for a in arch.sizing_axes],
                "wall_time_s": elapsed,
                "scheduler": scheduler or "in-process",
                "recommended": {k: v for k, v in best.items() if not k.startswith("_")} if best else None,
                "refined": refined,
                "axis_bounds": axis_bounds(frame, axes, arch, ps, points),
                "fingerprint": fingerprint,
            }
        },
    )
    if summary_rows:
        summary_rows[0] = {k: summary_rows[0][k] for k in study.SUMMARY_COLUMNS + study.EXTRA_COLUMNS}
    result = {
        "frame": frame,
        "detail": detail,
        "summary_rows": summary_rows,
        "manifest": man,
        "best": best,
        "refined": refined,
        "out_dir": Path(out_dir) if out_dir is not None else None,
    }
    if out_dir is not None:
        _write_run(Path(out_dir), man, summary_rows)
    counts = frame.status.value_counts().to_dict()
    print(f"effcompare: {n} variants in {elapsed:.1f} s: {counts}", file=sys.stderr)
    if best:
        print(
            f"effcompare: recommended {best['parameters']} fuel {best['row']['fuel_g']:.3f} g, "
            f"margin {best['margin']:.1%} ({best['margin_against']})",
            file=sys.stderr,
        )
        for note in best["edges"]:
            print(f"effcompare: {note['text']}", file=sys.stderr)
    return result


def _write_tables(out_dir: Path, frame: pd.DataFrame, detail: pd.DataFrame) -> None:
    from .cases import atomic_write_csv

    atomic_write_csv(out_dir / "sweep.csv", frame)
    atomic_write_csv(out_dir / "sweep_cycles.csv", detail)


def _write_run(out_dir: Path, man: dict, summary_rows: list[dict]) -> None:
    from .cases import write_run

    write_run(out_dir, man, summary_rows, {})
    try:
        from .report.sweep import build_sweep_report

        build_sweep_report(out_dir)
    except ImportError:
        pass


def write_sweep(out_dir: Path, result: dict) -> None:
    """The files of ``effcompare size`` (sweep.csv, sweep_cycles.csv, summary.csv, manifest.json,
    the report) from :func:`size`'s result."""
    out_dir = Path(out_dir)
    _write_tables(out_dir, result["frame"], result["detail"])
    _write_run(out_dir, result["manifest"], result["summary_rows"])


def _report_resume(chunk_dir: Path, fingerprint: dict, tasks) -> None:
    """Say what a rerun reuses and, when earlier chunks are stale, what changed; drop stale chunks."""
    from .cases import atomic_write_text

    state = chunk_dir / "fingerprint.json"
    current = {t[4].name for t in tasks}
    stale = [f for f in chunk_dir.glob("*__*__*.json") if f.name not in current]
    done = sum(1 for t in tasks if t[4].exists())
    if stale:
        try:
            old = json.loads(state.read_text())
        except (OSError, ValueError):
            old = None
        changes = what_changed(old, fingerprint) if old else ["no record of the inputs they were computed from"]
        print(
            f"effcompare: {len(stale)} earlier chunk(s) in {chunk_dir} are stale, changed: "
            f"{'; '.join(changes) or 'the inputs'}; recomputing {len(tasks) - done} of {len(tasks)} chunks",
            file=sys.stderr,
        )
        for f in stale:
            f.unlink(missing_ok=True)
    if done:
        print(f"effcompare: resuming, {done} of {len(tasks)} chunks already done (inputs unchanged)", file=sys.stderr)
    text = json.dumps(fingerprint, indent=1, sort_keys=True, default=str)
    try:
        same = state.read_text() == text
    except OSError:
        same = False
    if not same:  # a resumed run leaves the folder as it was
        atomic_write_text(state, text)


def recommend(
    frame: pd.DataFrame,
    axes: Mapping[str, np.ndarray],
    ps: ParamSet,
    arch: Architecture | None = None,
    points: Mapping[str, np.ndarray] | None = None,
) -> dict[str, Any] | None:
    """The feasible variant of least fuel, the limit its margin is measured against, and a note
    for each swept parameter whose recommended value lies on the edge of the grid."""
    from .limits import binding

    ok = frame[frame.status == "ok"]
    if ok.empty:
        return None
    i = ok.fuel_g.idxmin()
    r = frame.loc[i]
    params = {k: float(r[k]) for k in axes}
    against = ""
    if arch is not None:
        sub_ps = ps.with_overrides({k: float(points[k][int(r.variant)]) for k in axes}, where="si") if points else ps
        v = binding(arch.all_limits, r.to_dict(), sub_ps)
        if v is not None:
            against = v.limit.against(v.value, v.threshold, sub_ps)
    edges = []
    for k, values in axes.items():
        values = np.unique(values)
        if len(values) < 2:
            continue
        x = float(points[k][int(r.variant)]) if points else values[0]
        side = "smallest" if np.isclose(x, values[0]) else "largest" if np.isclose(x, values[-1]) else None
        if side and points:
            # the variant next to it along this axis, the other axes as recommended
            inward = values[1] if side == "smallest" else values[-2]
            same = np.ones(len(frame), bool)
            for o in axes:
                target = inward if o == k else float(points[o][int(r.variant)])
                same &= np.isclose(points[o], target)
            nb = frame[same]
            nb_ok = bool(len(nb)) and bool((nb.status == "ok").all())
            edges.append(_edge_note(k, side, values, ps, inward, nb_ok))
    return {
        "variant": int(r.variant),
        "parameters": {k: display(k, v, ps) for k, v in params.items()},
        "parameters_si": params,
        "margin": float(r.margin),
        "limit": str(r.get("limit", "") or ""),
        "margin_against": against,
        "edges": edges,
        "row": {k: (None if (isinstance(v, float) and math.isnan(v)) else v) for k, v in r.to_dict().items()},
    }


def _edge_note(path: str, side: str, values: np.ndarray, ps, inward: float, inward_ok: bool) -> dict:
    """A recommended value on the edge of its axis, and a grid to run next.

    When the variant next to it along the axis is feasible (and, being the least fuel, costs more),
    the fuel falls towards the edge: the optimum may lie beyond it, so widen. When that variant
    is not feasible, a limit lies between the two: refine between them (beyond the edge is
    untested, so widen as well)."""
    from .units import from_si

    p = ps.params[path]
    lo, hi = float(values[0]), float(values[-1])
    span = hi - lo
    if side == "smallest":
        start, stop = lo - span, hi
        floor = p.minimum_si if p.minimum_si is not None else (0.0 if p.positive else None)
        if floor is not None and start <= floor:
            start = floor + 0.5 * (lo - floor) if floor < lo else lo
    else:
        start, stop = lo, hi + span
        if p.maximum_si is not None and stop > p.maximum_si:
            stop = p.maximum_si
    num = 2 * len(values) - 1
    item = f"{path}={from_si(start, p.unit):.4g}:{from_si(stop, p.unit):.4g}:{num}"
    edge = lo if side == "smallest" else hi
    value = f"{from_si(edge, p.unit):.4g} {p.unit}"
    if inward_ok:
        text = (
            f"{path} = {value} is the {side} value of the grid and the fuel falls towards it: the optimum "
            f"may lie beyond it; widen the grid, e.g. --grid {item}"
        )
        refine_item = None
    else:
        a, b = sorted((inward, edge))
        refine_item = f"{path}={from_si(a, p.unit):.4g}:{from_si(b, p.unit):.4g}:5"
        text = (
            f"{path} = {value} is the {side} value of the grid, next to a variant that is not feasible "
            f"({from_si(inward, p.unit):.4g} {p.unit}): a limit lies between them; refine there, e.g. "
            f"--grid {refine_item}, and widen to test beyond the edge, e.g. --grid {item}"
        )
    return {
        "path": path,
        "side": side,
        "neighbour_feasible": inward_ok,
        "suggested_grid": item,
        "refine_grid": refine_item,
        "text": text,
    }


def axis_bounds(
    frame: pd.DataFrame,
    axes: Mapping[str, np.ndarray],
    arch: Architecture,
    ps: ParamSet,
    points: Mapping[str, np.ndarray],
) -> list[dict[str, Any]]:
    """For each declared sizing axis in the grid that has a safe direction (``SizingAxis.safer``):
    the smallest (or largest) value that keeps that axis's limits, for each value of the other
    swept axes (e.g. the charge pump with and without an accumulator)."""
    from .limits import batch_margins

    out = []
    for ax in arch.sizing_axes:
        if ax.path not in axes or not ax.safer or not ax.limits:
            continue
        lims = [lim for lim in arch.all_limits if lim.name in ax.limits]
        if not lims:
            continue
        m, _ = batch_margins(lims, frame, ps, points)
        keeps = np.all(np.where(np.isnan(m), True, m >= 0) & ~np.isnan(m).all(axis=1, keepdims=True), axis=1)
        keeps = keeps & (frame.status != "failed").to_numpy()
        g = frame.assign(_keeps=keeps)
        others = [k for k in axes if k != ax.path]
        groups = g.groupby(others) if others else [((), g)]
        for gkey, sub in groups:
            gkey = gkey if isinstance(gkey, tuple) else (gkey,)
            good = sub[sub._keeps]
            pick = (good[ax.path].min() if ax.safer == "larger" else good[ax.path].max()) if not good.empty else None
            out.append(
                {
                    "axis": ax.path,
                    "bound": "smallest" if ax.safer == "larger" else "largest",
                    "limits": list(ax.limits),
                    "fixed": dict(zip(others, map(float, gkey), strict=False)),
                    "value_si": None if pick is None else float(pick),
                    "value": None if pick is None else display(ax.path, float(pick), ps),
                }
            )
    return out


def _execute(arch_ref, label, sets, todo, chunk, solver, scheduler=None, n_workers=None):
    """Run the chunks ``todo`` (on Dask at ``scheduler``, or ``n_workers`` local processes) and save
    each one's rows; ``label`` names the architecture in the rows of a chunk that breaks."""
    from tqdm import tqdm

    def save(task, rows):
        from .cases import atomic_write_text

        atomic_write_text(task[4], json.dumps(rows, default=float))

    if not todo:
        return
    if scheduler:
        try:
            from dask.distributed import Client, as_completed
        except ImportError:
            raise InputError(
                "--scheduler needs dask[distributed] (pip install -e '.[distributed]')", key="--scheduler"
            ) from None
        try:
            client = Client(scheduler, timeout=15)
        except Exception as exc:  # something answers at the address, but not a Dask scheduler
            from .errors import RunError

            raise RunError(f"--scheduler {scheduler}: the address answers but no Dask scheduler could be reached "
                           f"there ({type(exc).__name__})") from None
    bar = tqdm(total=len(todo), unit="chunk", desc="sweep", file=sys.stderr, smoothing=0.3)
    if scheduler:
        try:
            futures = {client.submit(run_chunk, arch_ref, sets, t[1], t[3], solver, chunk, pure=False): t for t in todo}
            for fut in as_completed(futures):
                task = futures[fut]
                try:
                    rows = fut.result()
                except Exception as exc:  # a chunk that breaks: its variants are failed, others kept
                    rows = _failed_rows(label, task, f"chunk failed on the cluster: {type(exc).__name__}: {exc}")
                save(task, rows)
                bar.update(1)
        finally:
            client.close()
    else:
        if workers(n_workers, len(todo), True) > 1:  # what a broken pool left undone runs in this process
            todo = _execute_local_processes(
                arch_ref, label, sets, todo, chunk, solver, workers(n_workers, len(todo), True), save, bar
            )
        for task in todo:
            try:
                rows = run_chunk(arch_ref, sets, task[1], task[3], solver, chunk)
            except InputError:
                raise
            except Exception as exc:
                rows = _failed_rows(label, task, f"chunk failed: {type(exc).__name__}: {exc}")
            save(task, rows)
            bar.update(1)
    bar.close()


def _execute_local_processes(arch_ref, label, sets, todo, chunk, solver, n_workers, save, bar):
    """Chunks on ``n_workers`` local processes (spawned: JAX does not survive fork).

    Why processes and not threads: two XLA calls on two host threads of one process ran 1.8x
    faster but deadlocked now and then (solver.host_threads); separate processes share nothing.
    Each worker gets cores / workers CPU devices (``spawn_pool``) to split its chunks over.
    Each worker compiles the chunk program once (in parallel, or read from the compilation cache).
    Returns the tasks left undone if the pool itself broke (a worker could not start, e.g. a
    calling script without an ``if __name__ == "__main__"`` guard): they run in this process.
    """
    from concurrent.futures import as_completed
    from concurrent.futures.process import BrokenProcessPool

    done = set()
    try:
        with spawn_pool(n_workers) as pool:
            futures = {pool.submit(run_chunk, arch_ref, sets, t[1], t[3], solver, chunk): k for k, t in enumerate(todo)}
            for fut in as_completed(futures):
                task = todo[futures[fut]]
                try:
                    rows = fut.result()
                except (InputError, BrokenProcessPool):
                    raise
                except Exception as exc:  # a chunk that breaks: its variants failed, others kept
                    rows = _failed_rows(label, task, f"chunk failed in a worker process: {type(exc).__name__}: {exc}")
                save(task, rows)
                done.add(futures[fut])
                bar.update(1)
    except BrokenProcessPool as exc:
        print(
            f"effcompare: the worker processes stopped ({exc}); the remaining chunks run in this process",
            file=sys.stderr,
        )
    return [t for k, t in enumerate(todo) if k not in done]


def _failed_rows(label, task, reason):
    from .cases import EXTRA_COLUMNS, SUMMARY_COLUMNS

    n = len(next(iter(task[3].values())))
    row: dict = {k: float("nan") for k in SUMMARY_COLUMNS + EXTRA_COLUMNS}
    row.update(architecture=label, cycle=task[0], variant=0, status="failed", reason=reason)
    return [dict(row) for _ in range(n)]


def refine(
    arch_ref: str | os.PathLike[str] | ParamSet | Architecture,
    sets: dict,
    axes: dict,
    best: dict,
    cycle_refs: list,
    weights: dict,
    solver: dict,
    *,
    maxiter: int = 12,
    penalty: float = 200.0,
) -> dict:
    """Continuous optimum near the best grid point: jax.jacfwd through the simulation.

    Minimise the weighted fuel due to steering [g] + penalty * sum(max(0, g_i)^2) over the swept
    (continuous) parameters, g_i the normalised violations of the architecture's limits
    (``limits.violations``: the same declaration as the sweep's status and margin; a limit whose
    metric the best grid point lacks is left out), with scipy's L-BFGS-B inside the grid's
    bounds. Forward-mode derivatives: a handful of parameters against thousands of steps, so
    (1 + n) forward passes beat a reverse pass that stores every step.
    The result is simulated again through the ordinary path and checked against every limit.
    """
    from . import cases as study
    from .optimise import applicable_limits, fixed_step, limit_penalty, minimize, run_fixed, value_and_grad
    from .solver import SolverOptions

    paths = list(axes)
    lo = np.array([axes[k].min() for k in paths])
    hi = np.array([axes[k].max() for k in paths])
    x_best = np.array([best["_internal"][k] for k in paths])
    scale = np.where(x_best != 0, np.abs(x_best), 1.0)
    # the gradient goes through the fixed-step solver (at the sweep's --dt): its result is a smooth
    # function of the parameters, where the adaptive step sequence is piecewise; the refined
    # design is then checked with the sweep's own solver
    check = SolverOptions(**{**solver, "record": False})
    opts = fixed_step(check)
    cases = [study.resolve_case(arch_ref, c, sets) for c in cycle_refs]
    ps = cases[0].paramset
    applicable = applicable_limits(cases[0].arch, best.get("row") or {})
    multi = len(cases) > 1

    def objective(xn):
        x = xn * scale
        total: Any = 0.0
        for case in cases:
            out, p = run_fixed(case, opts, {k: x[i] for i, k in enumerate(paths)})
            f = out["integrals"]["fuel_steering"] * 1e3
            if multi:
                f = f * weights[case.cycle.name] * 3600.0 / case.cycle.duration
            total = total + f + penalty * limit_penalty(applicable, out, p, case)
        return total

    bounds = list(zip(lo / scale, hi / scale, strict=False))
    res = minimize(value_and_grad(objective), x_best / scale, bounds, maxiter=maxiter)
    grid_obj = res.start
    x_opt = res.x * scale
    # check through the ordinary path
    rows = []
    for case in cases:
        single = case.paramset.with_overrides({k: float(x_opt[i]) for i, k in enumerate(paths)}, where="si")
        sub = study.Case(case.arch_label, case.arch, single, case.cycle)
        rows.append(study.simulate_case(sub, check)[0])
    feasible = all(r["status"] == "ok" for r in rows)
    return {
        "parameters": {k: display(k, contract_si(k, float(x_opt[i]), ps), ps) for i, k in enumerate(paths)},
        "parameters_si": {k: contract_si(k, float(x_opt[i]), ps) for i, k in enumerate(paths)},
        "objective": float(res.fun),
        "grid_objective": grid_obj,
        "feasible": feasible,
        "statuses": {r["cycle"]: [r["status"], r["reason"]] for r in rows},
        "fuel_g": {r["cycle"]: r["fuel_g"] for r in rows},
        "iterations": res.iterations,
        "evaluations": res.evaluations,
        "message": str(res.message),
        "better_than_grid": bool(feasible and res.fun <= grid_obj + 1e-12),
        "constraints": [lim.name for lim in applicable],
    }
