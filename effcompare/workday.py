"""The working-day study: each architecture sized on the cycles, compared at its sized design
against a baseline, with the saving's uncertainty band and its sensitivity to the assumptions.

``effcompare study [-a ARCH]... [-c CYCLE]... [--weight CYCLE=SHARE]... [--baseline ARCH]
[--set PATH=VALUE]... [--samples N] [-o DIR]`` and ``effcompare.study(...)``.

1. Sizing. Each architecture's declared sizing axes (``Architecture.sizing_axes``; or a grid
   given per architecture) are swept on every cycle, the variants held to the architecture's
   declared limits (``limits.py``: the same tracking requirement, engine full-load torque and the
   architecture's own limits as ``size``), combined over the cycles as ``size`` does
   (``sizing._combine``), and the feasible variant of least steering fuel per working hour whose
   margin is at least ``min_margin`` is the sized design. Where no variant is feasible, the one of
   largest margin is kept, and the study's row says so (status ``infeasible``).
2. Uncertainty. Every numeric parameter with a ``range = [low, high]`` in its parameter file is
   uncertain (``params.Param.range_si``, with its ``range_source``); the synthetic maps enter
   through their scale factors (``pump.loss_scale``, ``ls_pump.loss_scale``,
   ``engine.bsfc_scale``). A parameter path that two architectures share (the vehicle file, the
   cylinder and hoses they have in common) is one uncertain quantity: it takes the same quantile
   of its range in both. ``samples`` joint samples of the quantiles come from a scrambled,
   seeded Latin hypercube (``scipy.stats.qmc.LatinHypercube``), uniform over each range; each
   architecture runs them at its sized design in vmapped batches of ``batch`` variants (one
   compiled program per architecture serves the sizing grid and the samples), and the saving of
   each sample against the baseline's same sample gives the 5-95 % band.
3. Sensitivity. The saving's derivative with respect to every uncertain parameter at once is
   reverse mode (``jax.value_and_grad``) through the adaptive RODAS4 run at the sized design,
   its step sequence held fixed (effcompare/adjoint.py: the run records its accepted steps, a
   ``lax.scan`` replays them, each step checkpointed, and one backward pass per cycle gives the
   derivative with respect to the whole parameter tree): the derivative of the discrete run
   along its own steps, as a fixed-step solver's is, the one ``jax.jvp`` through
   ``solver.simulate`` gives (equal to rounding along the same steps: tests/test_adjoint.py).
   Forward mode through the adaptive run was measured against ``jax.jacfwd`` through the fixed
   0.5 ms ROS2 run of ``size --refine``: within 1.5 % on dc_pump short_loading. A parameter the
   architecture reads when it is built (structural, a
   constant of its program) is differentiated by central difference at +-5 % instead; the
   ``method`` column says which. ``elasticity`` = d(saving)/d(parameter) x parameter / saving;
   ``saving_at_low_pct`` and ``saving_at_high_pct`` are simulated with that parameter at each end
   of its range and every other at its value.

The saving is the whole machine's: ``100 (1 - M_arch / M_baseline)``, M the machine's fuel in
litres per working hour of the cycle mix (base load of the cycles plus steering), positive =
saves.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from .errors import InputError
from .params import ParamSet, unranged_assumptions

WORKING_CYCLES = ("short_loading", "load_and_carry")  # the working cycles: a loader's day, not a test maneuver
DEFAULT_SAMPLES = 16
DEFAULT_BATCH = 32
# the parameters of each architecture whose range ends are simulated: the ones of largest
# linearised effect on its fuel over their range (derivative x range); the others' ends are the
# linear estimate from the same derivative (sensitivity.csv's ``ends`` says which)
DEFAULT_ENDS = 12
DEFAULT_SEED = 20260422
STANDBY_RPM = 1500.0  # the reference study's engine speed
CENTRAL_STEP = 0.05  # relative step of the central difference for structural parameters

STUDY_COLUMNS = (
    "architecture",
    "status",
    "reason",
    "design",
    "shaft_energy_J_per_h",
    "steering_fuel_L_per_h",
    "machine_fuel_L_per_h",
    "machine_fuel_saving_pct",
    "saving_p05_pct",
    "saving_p95_pct",
    "margin",
    "limit",
)
# extensions (the contract allows more columns)
STUDY_EXTRA = ("baseline", "machine_fuel_saving_L_per_h", "samples_ok", "samples", "standby_W", "samples_infeasible")
SENSITIVITY_COLUMNS = ("architecture", "parameter", "elasticity", "saving_at_low_pct", "saving_at_high_pct")
SENSITIVITY_EXTRA = ("method", "value", "low", "high", "unit", "range_source", "dsaving_dlnparam_pct", "swing_pct",
                     "ends")


@dataclasses.dataclass(frozen=True)
class Study:
    """A working-day study: ``table`` (study.csv, one row per architecture), ``sensitivity``
    (sensitivity.csv), ``summary`` (summary.csv: each architecture's sized design on each cycle),
    ``mix`` (mix.csv: the weighted working hour), ``samples`` (samples.csv: each joint sample's
    quantiles and savings), ``sweeps`` ({architecture: its sizing's sweep.csv frame}),
    ``standby`` (standby.csv: the draw at standstill, no steering) and ``manifest``."""

    table: pd.DataFrame
    sensitivity: pd.DataFrame
    summary: pd.DataFrame
    mix: pd.DataFrame
    samples: pd.DataFrame
    sweeps: Mapping[str, pd.DataFrame]
    sweep_cycles: Mapping[str, pd.DataFrame]
    standby: pd.DataFrame
    manifest: dict

    def write(self, dir: str | os.PathLike, overwrite: bool = False) -> Path:
        """study.csv, sensitivity.csv, summary.csv, mix.csv, samples.csv, standby.csv,
        sizing/ARCH/sweep.csv and sweep_cycles.csv, manifest.json and the report, written whole
        (effcompare.rundir)."""
        from .rundir import write_folder

        return write_folder(Path(dir), self._write, overwrite=overwrite)

    def _write(self, out: Path) -> None:
        import json

        from .cases import atomic_write_csv, atomic_write_text
        from .names import file_name

        atomic_write_csv(out / "study.csv", self.table)
        atomic_write_csv(out / "sensitivity.csv", self.sensitivity)
        atomic_write_csv(out / "summary.csv", self.summary)
        atomic_write_csv(out / "mix.csv", self.mix)
        atomic_write_csv(out / "samples.csv", self.samples)
        atomic_write_csv(out / "standby.csv", self.standby)
        for arch, frame in self.sweeps.items():
            atomic_write_csv(out / "sizing" / file_name(arch) / "sweep.csv", frame)
            atomic_write_csv(out / "sizing" / file_name(arch) / "sweep_cycles.csv", self.sweep_cycles[arch])
        atomic_write_text(out / "manifest.json", json.dumps(self.manifest, indent=2, default=str))
        try:
            from .report.study import build_study_report
        except ImportError:  # report module not installed
            return
        build_study_report(out)


def uncertain_paths(ps: ParamSet) -> list[str]:
    """The parameters the study samples and differentiates: those with a ``range`` (a parameter
    marked ``range_source = "fixed: <reason>"`` has none and is held at its value)."""
    return [k for k, p in ps.params.items() if p.range_si is not None]


# ---------------------------------------------------------------------------- batches
@dataclasses.dataclass
class _Arch:
    """One architecture of the study: its build, parameters (overrides applied) and results."""

    label: str
    arch: Any
    ps: Any
    design: dict = dataclasses.field(default_factory=dict)  # {path: internal SI}
    design_ps: Any = None
    status: str = "ok"
    reason: str = ""
    sweep: pd.DataFrame | None = None
    sweep_cycles: pd.DataFrame | None = None
    uncertain: list = dataclasses.field(default_factory=list)
    design_text: str = ""


def _cycle_arrays(cycles) -> dict:
    """Each cycle as the arrays of one program shape (the most rows of any): cycles of one
    mechanics model share an architecture's compiled program."""
    from .solver import CycleArrays, program_rows

    rows = max(program_rows(c.time.size) for c in cycles)
    return {c.name: CycleArrays.from_cycle(c, rows, 0, bins=rows) for c in cycles}


def _run_points(a: _Arch, ps, cycles, arrays, points: Mapping[str, np.ndarray], options, batch: int) -> dict:
    """Summary rows of the variants ``points`` ({path: internal SI values}) on each cycle, run in
    vmapped calls of exactly ``batch`` variants (the last padded): {cycle name: [row, ...]}."""
    from . import cases
    from .mechanics import MODELS
    from .params import broadcast_batch
    from .solver import run

    n = len(next(iter(points.values())))
    calls = -(-n // batch)
    idx = np.minimum(np.arange(calls * batch), n - 1)
    padded = {k: np.asarray(v, dtype=float)[idx] for k, v in points.items()}
    tree, _ = broadcast_batch(ps.tree(), padded)
    out: dict[str, list] = {}
    for cycle in cycles:
        rows: list[dict] = []
        for c in range(calls):
            part = _take(tree, slice(c * batch, (c + 1) * batch))
            res = run(a.arch, MODELS[cycle.mechanics], part, arrays[cycle.name], options, batched=True)
            for i in range(batch):
                k = c * batch + i
                if k >= n:
                    break
                single = ps.with_overrides({p: float(v[k]) for p, v in points.items()}, where="si")
                rows.append(cases.summarize(cases.Case(a.label, a.arch, single, cycle), _row(res, i)))
        out[cycle.name] = rows
    return out


def _take(tree, sl):
    import jax

    return jax.tree_util.tree_map(lambda x: x[sl], tree)


def _row(res, i):
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x)[i] if np.ndim(x) else x, res)


def _derivatives(a: _Arch, cycles, arrays, paths: list[str], weights, options,
                 steps: dict | None = None) -> tuple[float, dict[str, float]]:
    """The machine fuel per working hour of the mix [L/h] at the sized design and its derivative
    with respect to the log of each traced parameter in ``paths`` [L/h per unit relative change]:
    reverse mode along each cycle's recorded steps (effcompare/adjoint.py), one backward pass per
    cycle for every parameter at once. ``steps``: filled with each cycle's accepted steps."""
    import jax.numpy as jnp

    from . import adjoint
    from .errors import RunError
    from .mechanics import MODELS
    from .params import ParamTree

    if not paths:
        return float("nan"), {}
    ps = a.design_ps
    p = ParamTree({key: jnp.asarray(v, dtype=jnp.float64) for key, v in ps.tree().flat().items()})
    density = ps.value("engine.fuel_density")
    records = {}
    for cycle in cycles:
        rec = adjoint.record_steps(a.arch, MODELS[cycle.mechanics], options, p, arrays[cycle.name])
        if not rec["ok"]:
            raise RunError(f"{a.label} on {cycle.name}: the run at the sized design failed in the derivative pass")
        records[cycle.name] = rec
        if steps is not None:
            steps[cycle.name] = rec["steps"]
    # one replay length for the architecture's cycles: one compiled replay where they share mechanics
    length = max(adjoint.replay_length(r["steps"]) for r in records.values())
    total, grads = 0.0, np.zeros(len(paths))
    for cycle in cycles:
        value, grad = adjoint.fuel_gradient(a.arch, MODELS[cycle.mechanics], options, p, arrays[cycle.name],
                                            records[cycle.name], length)
        g = np.array([float(grad[k]) * float(ps.value(k)) for k in paths])  # d fuel / d ln(param)
        if not (math.isfinite(value) and np.all(np.isfinite(g))):
            raise RunError(f"{a.label} on {cycle.name}: the derivative at the sized design is not finite")
        per_h = weights[cycle.name] * 3600.0 / float(cycle.duration) / density * 1e3  # kg per cycle -> L/h
        total += value * per_h
        grads += g * per_h
    return total, dict(zip(paths, map(float, grads), strict=True))


# ---------------------------------------------------------------------------- sizing
def _size(a: _Arch, cycles, arrays, weights, grid, options, batch: int, min_margin: float) -> None:
    """Sweep the architecture's sizing axes (or ``grid``) on the cycles and keep the sized design."""
    from .arguments import _grid_axes
    from .sizing import _combine, contract_si, default_grid, display, grid_points, margins, parse_grid

    ps = a.ps
    if grid is None:
        items = default_grid(a.arch, ps)
        if not items:
            raise InputError(f"architecture '{ps.architecture}' declares no sizing axes: give it a grid", key="grid")
        axes = parse_grid(items, ps)
    elif isinstance(grid, Mapping):
        axes = _grid_axes(grid, ps)
    else:
        axes = parse_grid(list(grid), ps)
    points = grid_points(axes)
    n = len(next(iter(points.values())))
    per_cycle = _run_points(a, ps, cycles, arrays, points, options, batch)
    rows = _combine(per_cycle, weights, n)
    frame = pd.DataFrame(rows)
    for j, path in enumerate(axes):
        frame.insert(j, path, [contract_si(path, v, ps) for v in points[path]])
    frame["variant"] = np.arange(n)
    frame["margin"], frame["limit"] = margins(frame, a.arch, ps, points)
    a.sweep = frame
    a.sweep_cycles = pd.concat(
        [pd.DataFrame(per_cycle[c.name]).assign(variant=np.arange(n), **{p: points[p] for p in axes}) for c in cycles]
    )
    ok = frame[(frame.status == "ok") & (frame.margin >= min_margin)]
    if not ok.empty:
        i = int(ok.fuel_g.idxmin())
    else:
        alive = frame[frame.status != "failed"]
        if alive.empty:
            a.status, a.reason = "failed", "every variant of the sizing grid failed: " + str(frame.reason.iloc[0])
            return
        i = int(alive.margin.idxmax())
        a.status = "infeasible"
        a.reason = (
            f"no variant of the sizing grid is feasible with margin >= {min_margin:g}; the design of largest "
            f"margin is kept ({frame.reason[i]})"
        )
    a.design = {k: float(points[k][i]) for k in axes}
    a.design_ps = ps.with_overrides(a.design, where="si")
    a.design_text = "; ".join(f"{k}={display(k, contract_si(k, v, ps), ps)}" for k, v in a.design.items())


# ---------------------------------------------------------------------------- standby
def standby(a: _Arch, rpm: float = STANDBY_RPM) -> dict:
    """The draw of the sized design at standstill with no steering command: its steady standby
    state (``Architecture.initial_state``) at ``rpm`` (a governed engine at its steady speed with
    no base load, ``solver.model_initial_state``), shaft power and each loss [W]."""
    import jax.numpy as jnp

    from .cycles import as_cycle
    from .energy import CATEGORIES
    from .mechanics import MODELS
    from .solver import CycleArrays, _system, inputs_at, model_initial_state

    df = pd.DataFrame({"time_s": [0.0, 1.0], "articulation_cmd_deg": [0.0, 0.0], "speed_kmh": [0.0, 0.0],
                       "engine_speed_rpm": [rpm, rpm], "engine_base_torque_Nm": [0.0, 0.0]})
    df.attrs.update(name="standby", source="standstill, no steering command", mechanics="one_dof")
    cyc = CycleArrays.from_cycle(as_cycle(df))
    mech = MODELS["one_dof"]
    p = a.design_ps.tree()
    inp = inputs_at(cyc, jnp.asarray(0.0), p, mech)
    y0 = model_initial_state(a.arch, mech, p, inp)  # with the governed engine's speed state, where it has one
    _, aux = _system(a.arch, mech, p, cyc)(y0, jnp.asarray(0.0))
    rates = aux["rates"]
    row = {"architecture": a.label, "engine_speed_rpm": rpm, "shaft_power_W": float(rates["shaft"])}
    row.update({f"loss_{c}_W": float(rates[f"loss_{c}"]) for c in CATEGORIES})
    return row


# ---------------------------------------------------------------------------- one architecture's stages
def _say(t0: float, text: str) -> None:
    """A progress line on stderr, with the seconds since the study began (``t0``, wall clock: the
    same in a worker process)."""
    print(f"effcompare: {text} ({time.time() - t0:.0f} s)", file=sys.stderr, flush=True)


def _size_and_differentiate(a: _Arch, cycles, arrays, weights, grid, options, batch: int, min_margin: float,
                            t0: float) -> dict:
    """The first stage of one architecture: its sizing, then (for a sized design) the reverse-mode
    derivatives of its machine fuel by its traced uncertain parameters. Fills ``a``'s sizing
    fields; returns {"timings", "structural", "deriv", "fuel", "steps"} (the last four absent
    where no variant could be sized)."""
    timings: dict[str, float] = {}
    t1, c1 = time.time(), time.process_time()
    _size(a, cycles, arrays, weights, grid, options, batch, min_margin)
    timings[f"sizing_{a.label}_s"] = time.time() - t1
    timings[f"sizing_{a.label}_cpu_s"] = time.process_time() - c1  # every thread of the process
    _say(t0, f"{a.label}: sized {a.design_text} ({a.status}{': ' + a.reason if a.reason else ''})")
    if a.design_ps is None:
        return {"timings": timings}
    a.uncertain = uncertain_paths(a.design_ps)
    loose = unranged_assumptions(a.design_ps)
    if loose:
        _say(t0, f"{a.label}: {len(loose)} assumptions have neither a range nor a 'fixed: <reason>' marker and are "
             f"held at their values: {', '.join(loose[:5])}{' ...' if len(loose) > 5 else ''}")
    # a traced parameter whose derivative is exactly 0 has no effect on that architecture (a part
    # another configuration uses), so its end points need no run
    t1, c1 = time.time(), time.process_time()
    static = {k[1] for k in a.arch.paramset.static_reads() if k[0] == "parameter"}
    structural = [k for k in a.uncertain if k in static]
    traced = [k for k in a.uncertain if k not in static]
    steps: dict[str, int] = {}
    fuel, deriv = _derivatives(a, cycles, arrays, traced, weights, options, steps)
    timings[f"derivatives_{a.label}_s"] = time.time() - t1
    timings[f"derivatives_{a.label}_cpu_s"] = time.process_time() - c1  # every thread of the process
    _say(t0, f"{a.label}: derivatives of the machine fuel by {len(traced)} parameters, reverse mode along "
         f"{', '.join(f'{n} steps of {c}' for c, n in steps.items())}")
    return {"timings": timings, "structural": structural, "deriv": deriv, "fuel": fuel, "steps": steps}


def _runs_at_design(a: _Arch, cycles, arrays, weights, options, batch: int, union: list[str],
                    quantiles: np.ndarray, structural: list[str], deriv: dict[str, float], ends: int | None,
                    t0: float) -> dict:
    """The second stage of one sized architecture: one batch of runs at its sized design (nominal,
    each effective parameter at its range ends, the joint samples ``quantiles`` of the ``union``
    of uncertain paths), then the structural parameters' builds (range ends and +-5 %).
    Returns {"result": the batch's layout, mix rows and per-cycle rows, "timings"}."""
    from . import cases
    from .architectures.registry import build

    t1, c1 = time.time(), time.process_time()
    ps = a.design_ps
    layout: list[tuple[str, str]] = [("nominal", "")]
    values: list[dict[str, float]] = [{}]
    effective = [k for k in a.uncertain if k not in structural and deriv.get(k, 0.0) != 0.0]
    # linearised change of the fuel over the range [L/h]: |dF/dln p| x (high - low) / p
    reach = {k: abs(deriv[k]) * (ps.params[k].range_si[1] - ps.params[k].range_si[0]) / abs(ps.value(k))
             for k in effective}
    ranked = sorted(effective, key=reach.__getitem__, reverse=True)
    simulated = ranked if ends is None else ranked[:ends]
    for k in simulated:
        lo, hi = ps.params[k].range_si
        layout += [("low", k), ("high", k)]
        values += [{k: lo}, {k: hi}]
    cols = [union.index(k) for k in a.uncertain]
    for s in range(len(quantiles)):
        drawn = {}
        for k, j in zip(a.uncertain, cols, strict=True):
            lo, hi = ps.params[k].range_si
            drawn[k] = lo + quantiles[s, j] * (hi - lo)
        layout.append(("sample", str(s)))
        values.append(drawn)
    paths = list(a.uncertain) or list(a.design)
    points = {k: np.array([v.get(k, ps.value(k)) for v in values]) for k in paths}
    per_cycle = _run_points(a, ps, cycles, arrays, points, options, batch)
    mixes = [cases.weighted_mix_row({c.name: per_cycle[c.name][i] for c in cycles}, weights)
             for i in range(len(values))]
    # a structural parameter is a constant of the program: each of its values is a build of its own
    for k in structural:
        v = ps.value(k)
        lo, hi = ps.params[k].range_si
        points_k = (("low", lo), ("high", hi), ("minus", v * (1 - CENTRAL_STEP)), ("plus", v * (1 + CENTRAL_STEP)))
        for kind, x in points_k:
            ps_k = ps.with_overrides({k: x}, where="si")
            b_k = _Arch(a.label, build(ps_k), ps_k)
            rows_k = _run_points(b_k, ps_k, cycles, arrays, {k: np.array([x])}, options, batch)
            layout.append((kind, k))
            mixes.append(cases.weighted_mix_row({c.name: rows_k[c.name][0] for c in cycles}, weights))
    # the other effective parameters' ends: first order in the derivative about the nominal run
    f0 = float(mixes[0]["machine_fuel_L_per_h"])
    linear = {}
    for k in ranked[len(simulated):]:
        v = ps.value(k)
        linear[k] = {end: f0 + deriv[k] * (x / v - 1.0)
                     for end, x in zip(("low", "high"), ps.params[k].range_si, strict=True)}
    timings = {f"samples_{a.label}_s": time.time() - t1,
               f"samples_{a.label}_cpu_s": time.process_time() - c1}  # every thread of the process
    _say(t0, f"{a.label}: {len(values)} runs at the sized design (nominal, the range ends of {len(simulated)} of "
         f"{len(effective)} effective parameters, {len(quantiles)} samples)")
    return {"result": {"layout": layout, "mix": mixes, "per_cycle": per_cycle, "effective": effective,
                       "linear": linear},
            "timings": timings}


# ---------------------------------------------------------------------------- worker processes
_SIZED_FIELDS = ("design", "status", "reason", "sweep", "sweep_cycles", "design_text")


def _sized(a: _Arch) -> dict:
    """What the sizing found (``_SIZED_FIELDS``), to send back to the study's process."""
    return {k: getattr(a, k) for k in _SIZED_FIELDS} | {"sized": a.design_ps is not None}


def _apply_sized(a: _Arch, fields: Mapping[str, Any]) -> None:
    """A worker's sizing on the study's own copy of the architecture: the sized design's
    parameters are rebuilt from the design values, as ``_size`` builds them."""
    for k in _SIZED_FIELDS:
        setattr(a, k, fields[k])
    a.design_ps = a.ps.with_overrides(a.design, where="si") if fields["sized"] else None
    if a.design_ps is not None:
        a.uncertain = uncertain_paths(a.design_ps)


def _receive(payload: bytes) -> _Arch:
    """The architecture a worker was sent (``pickle``: an architecture class is sent by its
    module and name, so a plug-in's module must import in the worker)."""
    import pickle

    label, arch, ps = pickle.loads(payload)
    return _Arch(label, arch, ps)


def _stage1_task(payload: bytes, cycles, weights, grid, options, batch: int, min_margin: float, t0: float) -> dict:
    """``_size_and_differentiate`` in a worker process; {"unsent": why} where the architecture
    does not unpickle there (its module does not import), for the study's process to run it."""
    try:
        a = _receive(payload)
    except Exception as exc:
        return {"unsent": f"{type(exc).__name__}: {exc}"}
    out = _size_and_differentiate(a, cycles, _cycle_arrays(cycles), weights, grid, options, batch, min_margin, t0)
    out["sized"] = _sized(a)
    return out


def _stage2_task(payload: bytes, design: dict, cycles, weights, options, batch: int, union: list[str],
                 quantiles: np.ndarray, structural: list[str], deriv: dict[str, float], ends: int | None,
                 t0: float) -> dict:
    """``_runs_at_design`` in a worker process, the sized design rebuilt from its values."""
    try:
        a = _receive(payload)
    except Exception as exc:
        return {"unsent": f"{type(exc).__name__}: {exc}"}
    a.design = design
    a.design_ps = a.ps.with_overrides(design, where="si")
    a.uncertain = uncertain_paths(a.design_ps)
    return _runs_at_design(a, cycles, _cycle_arrays(cycles), weights, options, batch, union, quantiles, structural,
                           deriv, ends, t0)


def _payloads(archs: Sequence[_Arch], n_workers: int) -> tuple[dict[str, bytes], dict[str, str], int]:
    """What goes to the workers: ({label: the pickled architecture and parameters}, {label: why it
    runs in this process instead}, the workers to start). An architecture that does not pickle (a
    class defined inside a function, a lambda among its attributes) stays here; with fewer than
    two left to send, everything does (no pool)."""
    import pickle

    payloads: dict[str, bytes] = {}
    in_here: dict[str, str] = {}
    if n_workers <= 1:
        return payloads, in_here, 1
    for a in archs:
        try:
            payloads[a.label] = pickle.dumps((a.label, a.arch, a.ps))
        except Exception as exc:
            in_here[a.label] = f"cannot be sent to a worker process ({type(exc).__name__}: {exc})"
    if len(payloads) < 2:
        for label in payloads:
            in_here[label] = "the only architecture left for the workers"
        return {}, in_here, 1
    return payloads, in_here, min(n_workers, len(payloads))


def _children_cpu() -> float:
    """User + system CPU seconds of this process's ended and waited-for child processes."""
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _cost(a: _Arch) -> tuple[float, int]:
    """Order of an architecture's work, largest first: its solver's tolerance factor (a tighter
    one takes more steps: valve_hydrostatic's 0.1 makes its derivative pass the longest), then
    its count of uncertain parameters."""
    return (float(a.arch.tolerance_factor) ** -0.5, len(uncertain_paths(a.ps)))


def _on_pool(pool, jobs: Sequence[tuple[str, Any, tuple]]) -> dict[str, Any]:
    """Each job (label, task, arguments) on the pool, in the order given; {label: its result}.
    A job that raises ends the pool's processes (the others' work is of no use then) and its
    exception is raised here, as the same stage raises it in this process."""
    from concurrent.futures import as_completed

    from .workers import end_pool

    futures = {pool.submit(task, *args): label for label, task, args in jobs}
    out: dict[str, Any] = {}
    try:
        for fut in as_completed(futures):
            out[futures[fut]] = fut.result()
    except BaseException:
        end_pool(pool)
        raise
    return out


# ---------------------------------------------------------------------------- the study
def _resolve(refs, baseline, sets):
    from .architectures.registry import as_architecture, build

    archs: list[_Arch] = []
    for ref in refs:
        arch, ps = as_architecture(ref)
        own = {k: v for k, v in sets.items() if k in ps.params or k in ps.choices}
        if own:
            ps = ps.with_overrides(own)
            arch = build(ps)
        if any(x.label == ps.name for x in archs):
            raise InputError(f"architecture '{ps.name}' is given twice", key="-a")
        archs.append(_Arch(ps.name, arch, ps))
    used = {k for x in archs for k in sets if k in x.ps.params or k in x.ps.choices}
    unknown = [k for k in sets if k not in used]
    if unknown:
        from .params import _suggest

        allp = sorted({p for x in archs for p in x.ps.params})
        raise InputError(f"key '{unknown[0]}': no such parameter for the study's architectures "
                         f"{', '.join(x.label for x in archs)}{_suggest(unknown[0], allp)}",
                         file="--set", key=unknown[0])
    for x in archs:
        for k in sets:
            p = x.ps.params.get(k)
            if p is not None and p.range_si is not None and not p.range_si[0] <= p.value_si <= p.range_si[1]:
                from .units import from_si

                raise InputError(
                    f"key '{k}': value {p.value:g} {p.unit} lies outside its uncertainty range "
                    f"[{from_si(p.range_si[0], p.unit):g}, {from_si(p.range_si[1], p.unit):g}] {p.unit} "
                    f"({x.label}); a study samples that range around the value", file="--set", key=k)
    labels = [x.label for x in archs]
    base = baseline if baseline in labels else None
    if base is None:
        arch, ps = as_architecture(baseline)
        if ps.name in labels:
            base = ps.name
        else:
            own = {k: v for k, v in sets.items() if k in ps.params or k in ps.choices}
            if own:
                ps = ps.with_overrides(own)
                arch = build(ps)
            archs.insert(0, _Arch(ps.name, arch, ps))
            base = ps.name
    return archs, base


def study(
    architectures: Sequence[Any] | None = None,
    cycles: Sequence[Any] | None = None,
    weights: Mapping[str, float] | Sequence[str] | None = None,
    baseline: Any = "valve_hydrostatic",
    overrides: Mapping[str, Any] | None = None,
    samples: int = DEFAULT_SAMPLES,
    *,
    grids: Mapping[str, Any] | None = None,
    options: Any = None,
    seed: int = DEFAULT_SEED,
    batch: int = DEFAULT_BATCH,
    min_margin: float = 0.0,
    argv: Sequence[str] | None = None,
    ends: int | None = DEFAULT_ENDS,
    workers: int | str | None = 1,
) -> Study:
    """The working-day study (module docstring): size, compare, sample, differentiate.

    ``architectures``: names, files or objects (default: every registered architecture), the
    ``baseline`` added when missing; ``cycles``: default the working cycles (short_loading,
    load_and_carry); ``weights``: {cycle: share of a working hour} (unnamed cycles keep 1/n,
    then normalised) or ``CYCLE=SHARE`` items; ``overrides``: {PATH: value} as ``--set``, each
    applied to the architectures that have it; ``samples``: joint samples of the uncertain
    parameters (0: none, no band); ``grids``: {architecture: grid} for the sizing (a grid as
    ``size``'s: {PATH: values or (start, stop, num)}, or ``PATH=START:STOP:NUM`` items; default
    the declared sizing axes); ``options``: solver options as ``simulate`` takes them;
    ``seed``: of the sample (in the manifest); ``batch``: variants per vmapped call (one compiled
    program per architecture); ``min_margin``: the margin a sized design must keep; ``ends``: the
    parameters per architecture whose range ends are simulated (those of largest linearised effect
    on its fuel; None: all), the others' ends estimated linearly from their derivative;
    ``workers``: local processes that run the architectures side by side, as ``--workers``
    takes it (a count, or "auto": one per core; at most one per architecture; 1: in this
    process), each splitting a batch over as many CPU devices as this process (the same numbers
    bit for bit)."""
    from concurrent.futures.process import BrokenProcessPool

    import jax
    from scipy.stats import qmc

    from . import cases
    from .architectures.registry import names
    from .arguments import _options, _ref_label, _weight_items
    from .cases import LIMITATIONS
    from .cycles import as_cycle
    from .workers import spawn_pool
    from .workers import workers as count_workers

    started, t0, c0 = cases.now_utc(), time.time(), time.process_time()
    if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 0:
        raise InputError(f"--samples {samples!r} is not allowed: it must be a whole number >= 0", key="--samples")
    if ends is not None and (isinstance(ends, bool) or not isinstance(ends, (int, np.integer)) or ends < 0):
        raise InputError(f"ends {ends!r} is not allowed: it must be a whole number >= 0 (or None: all)", key="ends")
    if isinstance(batch, bool) or not isinstance(batch, (int, np.integer)) or batch < 1:
        raise InputError(f"batch {batch!r} is not allowed: it must be a whole number >= 1", key="batch")
    opts = _options(options, record=False)
    refs = list(architectures) if architectures else names()
    cycle_refs = list(cycles) if cycles else list(WORKING_CYCLES)
    archs, base = _resolve(refs, baseline, dict(overrides or {}))
    cycs = [as_cycle(c) for c in cycle_refs]
    if len({c.name for c in cycs}) != len(cycs):
        raise InputError("a cycle is given twice", key="-c")
    spellings = {os.fspath(r): c.name for r, c in zip(cycle_refs, cycs, strict=True)
                 if isinstance(r, (str, os.PathLike))}
    spellings.update({c.name: c.name for c in cycs})
    w = cases.parse_weights(_weight_items(weights), spellings) or {c.name: 1.0 / len(cycs) for c in cycs}
    grids = dict(grids or {})
    unknown = [g for g in grids if g not in {x.label for x in archs}]
    if unknown:
        raise InputError(f"grid for '{unknown[0]}': not one of the study's architectures "
                         f"{', '.join(x.label for x in archs)}", key="grid")
    arrays = _cycle_arrays(cycs)
    timings: dict[str, float] = {}

    def say(text):
        _say(t0, text)

    say(f"study of {', '.join(x.label for x in archs)} against {base} on {', '.join(c.name for c in cycs)}")
    # the stages of each architecture: in this process one after another, or (workers > 1) on
    # spawned worker processes side by side, the longest first; the quantiles of the joint
    # samples need the union of every sized architecture's uncertain paths, so the stages are
    # two rounds with that union taken in this process between them
    n_workers = count_workers(workers, len(archs))
    # architectures run in this process although workers were asked for, and why
    payloads, in_here, n_workers = _payloads(archs, n_workers)
    for label, why in in_here.items():
        say(f"{label} runs in this process: {why}")
    # each worker splits a batch over as many CPU devices as this process does: a variant's
    # arithmetic depends on the layout of the program its batch runs in (the same batch on one
    # device differs from its halves on two at the error control's level, valve_hydrostatic's
    # shaft energy by up to 5e-6 relative), so the workers' numbers are this process's bit for
    # bit; their device threads share the cores
    devices = len(jax.devices()) if n_workers > 1 else None
    children_cpu0 = _children_cpu()
    stage1: dict[str, dict] = {}
    stage2: dict[str, dict] = {}
    with contextlib.ExitStack() as stack:
        pool = stack.enter_context(spawn_pool(n_workers, devices)) if n_workers > 1 else None

        def on_workers(jobs):
            """{label: result} of the jobs sent to the workers; what a broken pool (a worker that
            could not start) or a worker without the architecture's module left undone is
            absent, for this process to run."""
            nonlocal pool
            if pool is None or not jobs:
                return {}
            try:
                got = _on_pool(pool, jobs)
            except BrokenProcessPool as exc:
                say(f"the worker processes stopped ({exc}); the rest of the study runs in this process")
                for label, *_ in jobs:
                    in_here.setdefault(label, "the worker processes stopped")
                pool = None
                return {}
            for label, out in list(got.items()):
                if "unsent" in out:
                    in_here[label] = f"cannot be received by a worker process ({out['unsent']})"
                    say(f"{label} runs in this process: {in_here[label]}")
                    del got[label]
            return got

        t1 = time.time()
        jobs: list[tuple[str, Any, tuple]] = [
            (a.label, _stage1_task, (payloads[a.label], cycs, w, grids.get(a.label), opts, batch, min_margin, t0))
            for a in sorted(archs, key=_cost, reverse=True) if a.label in payloads]
        got = on_workers(jobs)
        for a in archs:
            if a.label in got:
                _apply_sized(a, got[a.label]["sized"])
                stage1[a.label] = got[a.label]
            else:
                stage1[a.label] = _size_and_differentiate(a, cycs, arrays, w, grids.get(a.label), opts, batch,
                                                          min_margin, t0)
        timings["sizing_and_derivatives_s"] = time.time() - t1

        live = [a for a in archs if a.design_ps is not None]
        union = list(dict.fromkeys(k for a in live for k in a.uncertain))
        quantiles = (
            qmc.LatinHypercube(d=len(union), seed=seed).random(samples) if samples and union
            else np.zeros((0, len(union)))
        )
        deriv = {a.label: stage1[a.label]["deriv"] for a in live}
        fuel_nominal_grad = {a.label: stage1[a.label]["fuel"] for a in live}
        deriv_steps = {a.label: stage1[a.label]["steps"] for a in live}  # the steps each derivative pass replayed
        structural = {a.label: stage1[a.label]["structural"] for a in live}

        # one batch per architecture: nominal, each effective parameter at its range ends (and +-5 %
        # for the structural ones), then the joint samples
        t1 = time.time()
        jobs = [(a.label, _stage2_task, (payloads[a.label], a.design, cycs, w, opts, batch, union, quantiles,
                                         structural[a.label], deriv[a.label], ends, t0))
                for a in sorted(live, key=_cost, reverse=True) if a.label in payloads and a.label not in in_here]
        got = on_workers(jobs)
        for a in live:
            stage2[a.label] = got.get(a.label) or _runs_at_design(
                a, cycs, arrays, w, opts, batch, union, quantiles, structural[a.label], deriv[a.label], ends, t0)
        timings["runs_at_design_s"] = time.time() - t1
    workers_cpu = _children_cpu() - children_cpu0  # the workers' whole processes, start-up included
    for stage in ("sizing", "derivatives"):
        for a in archs:
            for k, v in stage1[a.label]["timings"].items():
                if k.startswith(stage + "_"):
                    timings[k] = v
    for a in live:
        timings.update(stage2[a.label]["timings"])
    results = {a.label: stage2[a.label]["result"] for a in live}

    def fuel(label: str, kind: str, key: str) -> float:
        """Machine fuel [L/h] of an architecture at a row of its batch; a range end that was not
        simulated: its linear estimate; the nominal where it has no such row (the parameter is
        not one of its own, or has no effect on it)."""
        r = results[label]
        try:
            i = r["layout"].index((kind, key))
        except ValueError:
            if key in r["linear"] and kind in ("low", "high"):
                return float(r["linear"][key][kind])
            i = 0
        m = r["mix"][i]
        return float(m["machine_fuel_L_per_h"]) if m["status"] != "failed" else float("nan")

    def saving(ma: float, mb: float) -> float:
        return 100.0 * (1.0 - ma / mb)

    def sample_status(label: str, s: int) -> str:
        """Status of an architecture's run of joint sample ``s`` (ok, infeasible or failed)."""
        r = results[label]
        return str(r["mix"][r["layout"].index(("sample", str(s)))]["status"])

    table, sens = [], []
    sample_rows: list[dict[str, Any]] = []
    for s in range(len(quantiles)):
        sample_rows.append({"sample": s, **{f"q_{k}": float(quantiles[s, j]) for j, k in enumerate(union)}})
    for a in archs:
        row: dict[str, Any] = {c: float("nan") for c in STUDY_COLUMNS + STUDY_EXTRA}
        row.update(architecture=a.label, status=a.status, reason=a.reason, design=a.design_text,
                   baseline=base, samples=len(quantiles), limit="")
        if a.label not in results or base not in results:
            row["reason"] = row["reason"] or f"the baseline {base} has no sized design"
            table.append(row)
            continue
        nom = results[a.label]["mix"][0]
        mb = fuel(base, "nominal", "")
        ma = float(nom["machine_fuel_L_per_h"])
        if a.status == "ok":
            row["status"], row["reason"] = nom["status"], nom["reason"]
        row.update(
            shaft_energy_J_per_h=float(nom["shaft_energy_J"]),
            steering_fuel_L_per_h=float(nom["fuel_L_per_h"]),
            machine_fuel_L_per_h=ma,
            machine_fuel_saving_pct=saving(ma, mb),
            machine_fuel_saving_L_per_h=mb - ma,
            margin=nom["margin"],
            limit=nom["limit"],
        )
        # the band is over the samples at which the sized design and the baseline's both meet
        # their requirements: an infeasible sample (say, tracking lost at high friction) is a
        # design that would be sized again there, not the same comparison
        sv, infeasible = [], 0
        for s in range(len(quantiles)):
            x = saving(fuel(a.label, "sample", str(s)), fuel(base, "sample", str(s)))
            status = sample_status(a.label, s)
            sample_rows[s][f"saving_{a.label}_pct"] = x
            sample_rows[s][f"status_{a.label}"] = status
            both = (status, sample_status(base, s))
            if both == ("ok", "ok") and math.isfinite(x):
                sv.append(x)
            elif "failed" not in both:
                infeasible += 1
        good = np.array(sv)
        row["samples_ok"] = int(good.size)
        row["samples_infeasible"] = infeasible
        if good.size:
            row["saving_p05_pct"], row["saving_p95_pct"] = (float(v) for v in np.percentile(good, [5, 95]))
        table.append(row)
        if a.label == base:
            continue
        # sensitivity of this architecture's saving: its own uncertain parameters and the baseline's
        s_nom = saving(ma, mb)
        fa, fb = fuel_nominal_grad.get(a.label, math.nan), fuel_nominal_grad.get(base, math.nan)
        s_grad = saving(fa, fb) if math.isfinite(fa + fb) else s_nom
        b = next(x for x in live if x.label == base)
        for k in dict.fromkeys(a.uncertain + b.uncertain):
            own = a.design_ps.params.get(k) if k in a.uncertain else None
            pb = b.design_ps.params.get(k) if k in b.uncertain else None
            p = own if own is not None else pb
            assert p is not None and p.range_si is not None
            is_struct = k in structural[a.label] or k in structural[base]
            lo_s = saving(fuel(a.label, "low", k), fuel(base, "low", k))
            hi_s = saving(fuel(a.label, "high", k), fuel(base, "high", k))
            if is_struct:
                minus = saving(fuel(a.label, "minus", k), fuel(base, "minus", k))
                plus = saving(fuel(a.label, "plus", k), fuel(base, "plus", k))
                d = (plus - minus) / (2 * CENTRAL_STEP)
                method = f"central difference at +-{CENTRAL_STEP:.0%} (structural: read when the architecture is built)"
                s_ref = s_nom
            else:
                dma = deriv[a.label].get(k, 0.0) if own is not None else 0.0
                dmb = deriv[base].get(k, 0.0) if pb is not None else 0.0
                d = -100.0 * (dma * fb - fa * dmb) / fb**2
                method = ("reverse mode (jax.grad along the adaptive run's recorded steps, held fixed)"
                          if opts.method == "adaptive" else
                          f"reverse mode (jax.grad through the fixed {opts.dt:g} s step)")
                s_ref = s_grad
            from .units import from_si

            lin = [x for x, q in ((a.label, own), (base, pb)) if q is not None and k in results[x]["linear"]]
            sens.append({
                "architecture": a.label,
                "parameter": k,
                "elasticity": d / s_ref if s_ref else float("nan"),
                "saving_at_low_pct": lo_s,
                "saving_at_high_pct": hi_s,
                "method": method,
                "value": from_si(p.value_si, p.unit),
                "low": from_si(p.range_si[0], p.unit),
                "high": from_si(p.range_si[1], p.unit),
                "unit": p.unit,
                "range_source": p.range_source,
                "dsaving_dlnparam_pct": d,
                "swing_pct": abs(hi_s - lo_s),
                "ends": "linear (derivative) for " + ", ".join(lin) if lin else "simulated",
            })
    sens_frame = pd.DataFrame(sens, columns=list(SENSITIVITY_COLUMNS + SENSITIVITY_EXTRA))
    if not sens_frame.empty:
        sens_frame = sens_frame.sort_values(["architecture", "swing_pct"], ascending=[True, False], kind="stable")
    summary_rows = [r for a in live for c in cycs for r in [results[a.label]["per_cycle"][c.name][0]]]
    mix_rows = []
    for a in live:
        m = dict(results[a.label]["mix"][0])
        m["weights"] = ";".join(f"{c}={v:.6g}" for c, v in w.items())
        mix_rows.append(m)
    standby_rows = [standby(a) for a in live]
    for row in table:
        for sb in standby_rows:
            if sb["architecture"] == row["architecture"]:
                row["standby_W"] = sb["shaft_power_W"]
    timings["total_s"] = time.time() - t0
    timings["parent_cpu_s"] = time.process_time() - c0
    timings["workers_cpu_s"] = workers_cpu
    timings["total_cpu_s"] = timings["parent_cpu_s"] + workers_cpu
    case_list = [cases.Case(a.label, a.arch, a.design_ps, c) for a in live for c in cycs]
    manifest = cases.manifest(
        list(sys.argv if argv is None else argv),
        case_list,
        opts,
        started,
        {
            "limitations": LIMITATIONS,
            "study": {
                "baseline": base,
                "weights": w,
                "saving": "100 x (1 - machine fuel of the architecture / machine fuel of the baseline), litres per "
                "working hour of the weighted cycles (base load plus steering); positive = saves",
                "designs": {a.label: {"parameters_si": a.design, "text": a.design_text,
                                      "status": a.status, "reason": a.reason} for a in archs},
                "min_margin": min_margin,
                "samples": len(quantiles),
                "sampler": "scipy.stats.qmc.LatinHypercube (scrambled), uniform over each range",
                "seed": seed,
                "uncertain_parameters": {k: {a.label: list(a.design_ps.params[k].range_si)
                                             for a in live if k in a.design_ps.params} for k in union},
                "shared_parameters": "a path two architectures have takes the same quantile of its range in both",
                "fixed_parameters": {k: p.range_source for a in live for k, p in a.design_ps.params.items()
                                     if p.fixed},
                "assumptions_without_range": {a.label: unranged_assumptions(a.design_ps) for a in live},
                "band": "5th and 95th percentiles of the saving over the samples at which the architecture and the "
                "baseline are both feasible (status ok); samples_infeasible counts the others",
                "sensitivity": "reverse mode (jax.grad) along the adaptive run's recorded steps, held fixed "
                "(traced parameters: effcompare/adjoint.py); central "
                f"difference at +-{CENTRAL_STEP:.0%} (structural); elasticity = d saving / d parameter x "
                "parameter / saving",
                "derivative_steps": deriv_steps,
                "batch": batch,
                "ends": "simulated for all effective parameters" if ends is None else
                f"simulated for the {ends} parameters of largest |d fuel / d ln p| x range / p per architecture, "
                "the others first order in their derivative",
                "standby_engine_speed_rpm": STANDBY_RPM,
                "timings_s": timings,
                "workers": {"processes": n_workers, "devices_per_process": devices,
                            "in_this_process": in_here,
                            "how": "each architecture's sizing and derivatives, then its runs at the sized design, "
                            "on one of the processes, the longest first (workday._cost); the quantiles of the "
                            "joint samples in the study's process between the two"},
                "architectures": [_ref_label(r) for r in refs],
            },
        },
    )
    from .cases import EXTRA_COLUMNS, MIX_COLUMNS, SUMMARY_COLUMNS

    say(f"done in {timings['total_s']:.0f} s")
    return Study(
        table=pd.DataFrame(table, columns=list(STUDY_COLUMNS + STUDY_EXTRA)),
        sensitivity=sens_frame.reset_index(drop=True),
        summary=pd.DataFrame(summary_rows, columns=list(SUMMARY_COLUMNS + EXTRA_COLUMNS)),
        mix=pd.DataFrame(mix_rows, columns=list(MIX_COLUMNS)),
        samples=pd.DataFrame(sample_rows),
        sweeps={a.label: a.sweep for a in archs if a.sweep is not None},
        sweep_cycles={a.label: a.sweep_cycles for a in archs if a.sweep_cycles is not None},
        standby=pd.DataFrame(standby_rows),
        manifest=manifest,
    )
