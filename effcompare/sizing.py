"""Sizing: vectorised design sweeps over a grid, feasibility per variant, the best design.

``effcompare size -a ARCH -c CYCLE [-c CYCLE]... --grid PATH=START:STOP:NUM [--grid ...]``

The grid is the product of its axes. Variants run in chunks of ``--chunk`` through one vmapped,
jit-compiled call per chunk (the last chunk is padded to the same size, so one compilation
serves the sweep); only scalars come back (no time series), so memory is bounded by the chunk.
Each finished chunk is written to ``DIR/chunks/`` at once: an interrupted sweep, rerun with the
same ``-o DIR`` and the same grid, resumes from its finished chunks. A variant that diverges is
``failed`` and every other row is kept. With ``--scheduler ADDRESS`` the chunks are tasks on a
Dask distributed cluster (each task vmaps its chunk); without it, on ``--workers`` local
processes (default: one per available core, at most one per chunk).

With several cycles a design must satisfy every one; energies and fuel are weighted by each
cycle's share of a working hour (``--weight CYCLE=SHARE``; equal shares by default) and
``sweep.csv`` reports them per working hour of that mix (``duration_s`` = 3600).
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
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import InputError
from .units import parse_value

STATUS_ORDER = {"ok": 0, "infeasible": 1, "failed": 2}


def parse_grid(items, ps) -> dict[str, np.ndarray]:
    axes = {}
    for item in items:
        if "=" not in item:
            raise InputError(f"--grid '{item}' is not of the form PATH=START:STOP:NUM", key="--grid")
        path, spec = (s.strip() for s in item.split("=", 1))
        if path not in ps.params:
            from .params import _suggest

            raise InputError(
                f"key '{path}': no such numeric parameter for architecture '{ps.architecture}'{_suggest(path, ps.params)}",
                file="--grid",
                key=path,
            )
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


def contract_si(path: str, value: float, ps) -> float:
    """SI value for sweep.csv: displacements per revolution (m^3/rev), others SI base."""
    unit = ps.params[path].unit
    return value * 2 * math.pi if _is_per_rev(unit) else value


def _is_per_rev(unit: str) -> bool:
    return "/rev" in unit.replace(" ", "")


def display(path: str, contract_value: float, ps) -> str:
    """'22 cm^3/rev' from a sweep.csv value (contract SI)."""
    from .units import from_si

    unit = ps.params[path].unit
    internal = contract_value / (2 * math.pi) if _is_per_rev(unit) else contract_value
    return f"{from_si(internal, unit):.4g} {unit}"


def _slice(tree, i):
    import jax

    return jax.tree_util.tree_map(lambda a: np.asarray(a)[i] if np.ndim(a) else a, tree)


def _solver_kw(args) -> dict:
    """The solver settings of a run, as plain data (a Dask task, the resume key, the manifest)."""
    from .simulate import solver_options

    opts = solver_options(args, record=False)
    return {k: v for k, v in dataclasses.asdict(opts).items() if k != "record"}


def run_chunk(arch_ref: str, sets: dict, cycle_ref: str, points: dict, solver: dict, chunk_size: int) -> list[dict]:
    """Simulate one chunk of variants on one cycle (a task: rebuilds everything from names)."""
    from . import study
    from .params import broadcast_batch
    from .simulate import SolverOptions, run

    case = study.resolve_case(arch_ref, cycle_ref, sets)
    n = len(next(iter(points.values())))
    padded = {k: np.concatenate([v, np.repeat(v[-1:], chunk_size - n)]) for k, v in points.items()}
    batch, _ = broadcast_batch(case.paramset.tree(), padded)
    out = run(case.arch, case.mechanics, batch, case.cycle, SolverOptions(**{**solver, "record": False}), batched=True)
    rows = []
    for i in range(n):
        single = case.paramset.with_overrides({k: float(v[i]) for k, v in points.items()}, where="si")
        sub = study.Case(case.arch_label, case.arch, single, case.cycle)
        rows.append(study.summarize(sub, _slice(out, i)))
    return rows


def _combine(per_cycle: dict[str, list[dict]], weights: dict[str, float], n: int) -> list[dict]:
    """One row per variant: worst status over the cycles; energies per working hour of the mix.

    Peaks are the largest over the cycles (the torque margin and the smallest step the smallest),
    the whole machine's litres per hour the weighted mean of the cycles' rates, the solver counts
    the sum over one run of each cycle; the other columns come from the worst cycle's row."""
    from .study import EXTRA_COLUMNS, SUMMARY_COLUMNS

    cycles = list(per_cycle)
    if len(cycles) == 1:
        return per_cycle[cycles[0]]
    additive = [c for c in SUMMARY_COLUMNS if c.endswith("_J") or c in ("fuel_g", "fuel_L", "machine_fuel_g")]
    out = []
    for i in range(n):
        rows = [per_cycle[c][i] for c in cycles]
        worst = max(rows, key=lambda r: STATUS_ORDER[r["status"]])
        row = {k: worst[k] for k in SUMMARY_COLUMNS + EXTRA_COLUMNS}
        row["cycle"] = "+".join(cycles)
        row["status"] = worst["status"]
        row["reason"] = "; ".join(f"{c}: {r['reason']}" for c, r in zip(cycles, rows) if r["reason"])
        row["duration_s"] = 3600.0
        for k in additive:
            row[k] = sum(weights[c] * 3600.0 / r["duration_s"] * r[k] for c, r in zip(cycles, rows))
        row["tracking_max_deg"] = max(r["tracking_max_deg"] for r in rows)
        row["tracking_rms_deg"] = math.sqrt(sum(weights[c] * r["tracking_rms_deg"] ** 2 for c, r in zip(cycles, rows)))
        for k, f in (("peak_pressure_bar", max), ("peak_shaft_power_W", max), ("min_low_pressure_bar", min)):
            vals = [r[k] for r in rows if not (isinstance(r[k], float) and math.isnan(r[k]))]
            row[k] = f(vals) if vals else float("nan")
        for k, f in (("peak_motor_current_A", max), ("peak_bus_power_W", max), ("engine_overload_Nm", max),
                     ("engine_torque_margin_Nm", min), ("solver_min_step_s", min)):
            vals = [r[k] for r in rows if k in r and not (isinstance(r[k], float) and math.isnan(r[k]))]
            row[k] = f(vals) if vals else float("nan")
        for k in ("solver_steps", "solver_rejected_steps", "solver_lu_rejections"):  # one run of each cycle
            row[k] = sum(r[k] for r in rows)
        # litres per hour of the mix: the cycles' rates weighted by their shares of the hour
        row["machine_fuel_L_per_h"] = sum(weights[c] * r["machine_fuel_L_per_h"] for c, r in zip(cycles, rows))
        row["steering_efficiency"] = row["actuator_work_J"] / row["shaft_energy_J"] if row["shaft_energy_J"] else float("nan")
        row["balance_residual_rel"] = max(abs(r["balance_residual_rel"]) for r in rows)
        row["fuel_L_per_h"] = row["fuel_L"]
        out.append(row)
    return out


def margins(row: dict, ps) -> float:
    """Smallest relative slack to the feasibility limits (> 0 inside the feasible region)."""
    slack = [1.0 - row["tracking_max_deg"] / math.degrees(ps.value("requirement.tracking_max"))]
    if "requirement.low_pressure_min" in ps.params and not math.isnan(row["min_low_pressure_bar"]):
        lo = ps.value("requirement.low_pressure_min") / 1e5
        slack.append(row["min_low_pressure_bar"] / lo - 1.0 if lo > 0 else 1.0)
    if "relief.cracking" in ps.params and not math.isnan(row["peak_pressure_bar"]):
        lim = (ps.value("relief.cracking") + ps.value("low_pressure.relief_cracking")) / 1e5
        slack.append(1.0 - row["peak_pressure_bar"] / lim)
    return min(slack)


def run_size(args) -> int:
    from . import study
    from .architectures.registry import resolve_architecture

    sets = {}
    for item in args.set or []:
        if "=" not in item:
            raise InputError(f"--set '{item}' is not of the form PATH=VALUE", key="--set")
        k, v = item.split("=", 1)
        sets[k.strip()] = v.strip()
    _, ps = resolve_architecture(args.architecture)
    if sets:
        ps = ps.with_overrides(sets)
    axes = parse_grid(args.grid, ps)
    points = grid_points(axes)
    n = len(next(iter(points.values())))
    cycles = [study.resolve_cycle(c) for c in args.cycle]
    names = [c.name for c in cycles]
    weights = {c: 1.0 / len(cycles) for c in names}
    for item in args.weight or []:
        if "=" not in item:
            raise InputError(f"--weight '{item}' is not of the form CYCLE=SHARE", key="--weight")
        c, w = item.split("=", 1)
        if c not in weights:
            raise InputError(f"--weight '{item}': cycle '{c}' is not one of the chosen cycles {', '.join(names)}", key="--weight")
        try:
            weights[c] = float(w)
        except ValueError:
            raise InputError(f"--weight '{item}': share '{w}' is not a number", key="--weight") from None
        if not 0 <= weights[c]:
            raise InputError(f"--weight '{item}': share must be >= 0", key="--weight")
    total = sum(weights.values())
    if total <= 0:
        raise InputError("--weight: the shares add up to 0", key="--weight")
    weights = {k: v / total for k, v in weights.items()}
    chunk = max(1, min(int(args.chunk), n))
    workers(args, 1)  # a bad --workers stops here, before anything runs
    out_dir = Path(args.output) if args.output else study.new_output_dir("size")
    chunk_dir = out_dir / "chunks"
    chunk_dir.mkdir(parents=True, exist_ok=True)
    key = json.dumps({"arch": args.architecture, "sets": sets, "grid": {k: v.tolist() for k, v in axes.items()},
                      "cycles": names, "solver": _solver_kw(args), "chunk": chunk}, sort_keys=True)
    digest = hashlib.sha256(key.encode()).hexdigest()[:16]
    started = study.now_utc()
    tasks = []
    for cref, cname in zip(args.cycle, names):
        for k0 in range(0, n, chunk):
            f = chunk_dir / f"{digest}__{cname}__{k0 // chunk:05d}.json"
            sub = {p: v[k0 : k0 + chunk] for p, v in points.items()}
            tasks.append((cname, cref, k0, sub, f))
    todo = [t for t in tasks if not t[4].exists()]
    if len(todo) < len(tasks):
        print(f"effcompare: resuming, {len(tasks) - len(todo)} of {len(tasks)} chunks already done", file=sys.stderr)
    t0 = time.time()
    _execute(args, sets, todo, chunk)
    elapsed = time.time() - t0
    per_cycle = {c: [] for c in names}
    for cname, _, _, _, f in tasks:
        per_cycle[cname].extend(json.loads(f.read_text()))
    rows = _combine(per_cycle, weights, n)
    cols = list(axes)
    frame = pd.DataFrame(rows)
    for j, pth in enumerate(cols):
        frame.insert(j, pth, [contract_si(pth, v, ps) for v in points[pth]])
    frame["variant"] = np.arange(n)
    frame["margin"] = [margins(r, ps) for r in rows]
    study.atomic_write_csv(out_dir / "sweep.csv", frame)
    detail = pd.concat(
        [pd.DataFrame(per_cycle[c]).assign(variant=np.arange(n), **{p: points[p] for p in cols}) for c in names]
    )
    study.atomic_write_csv(out_dir / "sweep_cycles.csv", detail)
    best = recommend(frame, axes, ps)
    if best:
        best["_internal"] = {k: float(points[k][best["variant"]]) for k in axes}
    refined = None
    if best and getattr(args, "refine", False):
        print("effcompare: gradient refinement from the best grid point ...", file=sys.stderr)
        refined = refine(args.architecture, sets, axes, best, args.cycle, weights, _solver_kw(args))
    summary_rows = [best["row"]] if best else []
    cases = [study.Case(ps.name, None, ps, c) for c in cycles]
    man = study.manifest(
        sys.argv, cases, __import__("effcompare.simulate", fromlist=["SolverOptions"]).SolverOptions(**{**_solver_kw(args), "record": False}), started,
        {
            "sweep": {
                "axes": {k: {"values_si": v.tolist(), "unit": ps.params[k].unit} for k, v in axes.items()},
                "variants": n,
                "chunk": chunk,
                "workers": "dask: " + str(args.scheduler) if args.scheduler else workers(args, -(-n // chunk) * len(names), True),
                "weights": weights,
                "energy_basis": "per cycle" if len(names) == 1 else "per working hour of the weighted cycle mix",
                "thresholds": {k: {"value": p.value, "unit": p.unit} for k, p in ps.params.items() if k.startswith("requirement.")},
                "wall_time_s": elapsed,
                "scheduler": args.scheduler or "in-process",
                "recommended": {k: v for k, v in best.items() if not k.startswith("_")} if best else None,
                "refined": refined,
                "charge_pump": charge_pump_sizing(frame, axes, ps),
            }
        },
    )
    if summary_rows:
        summary_rows[0] = {k: summary_rows[0][k] for k in study.SUMMARY_COLUMNS + study.EXTRA_COLUMNS}
    study.write_run(out_dir, man, summary_rows, {})
    try:
        from .report.sweep import build_sweep_report

        build_sweep_report(out_dir)
    except ImportError:
        pass
    counts = frame.status.value_counts().to_dict()
    print(f"effcompare: {n} variants in {elapsed:.1f} s: {counts}", file=sys.stderr)
    if best:
        print(f"effcompare: recommended {best['parameters']} fuel {best['row']['fuel_g']:.3f} g, margin {best['margin']:.1%}", file=sys.stderr)
    print(str(out_dir))
    return 0


def recommend(frame: pd.DataFrame, axes, ps):
    ok = frame[frame.status == "ok"]
    if ok.empty:
        return None
    i = ok.fuel_g.idxmin()
    r = frame.loc[i]
    params = {k: float(r[k]) for k in axes}
    return {
        "variant": int(r.variant),
        "parameters": {k: display(k, v, ps) for k, v in params.items()},
        "parameters_si": params,
        "margin": float(r.margin),
        "row": {k: (None if (isinstance(v, float) and math.isnan(v)) else v) for k, v in r.to_dict().items()},
    }


def charge_pump_sizing(frame, axes, ps):
    """Smallest charge displacement that keeps the low side above its minimum on every cycle,
    for each value of the other swept axes (e.g. with and without an accumulator)."""
    key = "charge_pump.displacement"
    if key not in axes or "requirement.low_pressure_min" not in ps.params:
        return None
    lo = ps.value("requirement.low_pressure_min") / 1e5
    others = [k for k in axes if k != key]
    out = []
    groups = frame.groupby(others) if others else [((), frame)]
    for gkey, g in groups:
        gkey = gkey if isinstance(gkey, tuple) else (gkey,)
        good = g[(g.min_low_pressure_bar >= lo) & (g.status != "failed")]
        smallest = float(good[key].min()) if not good.empty else None
        out.append({"fixed": dict(zip(others, map(float, gkey))), "smallest_charge_displacement_m3_rev": smallest,
                    "low_pressure_min_bar": lo})
    return out


def _execute(args, sets, todo, chunk):
    from tqdm import tqdm

    def save(task, rows):
        from .study import atomic_write_text

        atomic_write_text(task[4], json.dumps(rows, default=float))

    if not todo:
        return
    bar = tqdm(total=len(todo), unit="chunk", desc="sweep", file=sys.stderr, smoothing=0.3)
    if args.scheduler:
        try:
            from dask.distributed import Client, as_completed
        except ImportError:
            raise InputError("--scheduler needs dask[distributed] (pip install -e '.[distributed]')", key="--scheduler") from None
        client = Client(args.scheduler)
        try:
            futures = {
                client.submit(run_chunk, args.architecture, sets, t[1], t[3], _solver_kw(args), chunk, pure=False): t for t in todo
            }
            for fut in as_completed(futures):
                task = futures[fut]
                try:
                    rows = fut.result()
                except Exception as exc:  # a chunk that breaks: its variants are failed, others kept
                    rows = _failed_rows(args, sets, task, f"chunk failed on the cluster: {type(exc).__name__}: {exc}")
                save(task, rows)
                bar.update(1)
        finally:
            client.close()
    else:
        if workers(args, len(todo), True) > 1:  # what a broken pool left undone runs in this process
            todo = _execute_local_processes(args, sets, todo, chunk, workers(args, len(todo), True), save, bar)
        for task in todo:
            try:
                rows = run_chunk(args.architecture, sets, task[1], task[3], _solver_kw(args), chunk)
            except InputError:
                raise
            except Exception as exc:
                rows = _failed_rows(args, sets, task, f"chunk failed: {type(exc).__name__}: {exc}")
            save(task, rows)
            bar.update(1)
    bar.close()


def available_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def workers(args, chunks: int, split_batches: bool = False) -> int:
    """Local worker processes for ``chunks`` chunks: ``--workers`` (a count, or auto: one per core).

    ``split_batches`` (``size``, whose chunks are batches of variants): auto counts the cores this
    process's devices leave over, as a batch is already split over its devices
    (``simulate.batch_devices``: one per core, so auto is one process). Measured on 2 cores,
    dc_pump static_loading N = 1024: one process on 2 devices 1.86 ms per variant, two processes
    on one device each 2.18 ms (benchmarks/results/benchmark.json, session 10; 1.95 and 2.23 ms
    in the run before it)."""
    value = str(getattr(args, "workers", None) or "auto").strip()
    if value == "auto":
        n = available_cores()
        if split_batches:
            import jax

            n = max(1, n // len(jax.devices()))
    else:
        try:
            n = int(value)
        except ValueError:
            n = 0
        if n < 1:
            raise InputError(f"--workers {value!r} is not allowed: it must be a whole number >= 1, or auto", key="--workers")
    return max(1, min(n, chunks))


def _worker_init(devices: int = 1):
    """A chunk worker: the command line's compilation cache, one host thread (the process is the
    unit), ``devices`` CPU devices (the cores shared out among the workers)."""
    os.environ["EFFCOMPARE_THREADS"] = "1"
    from . import set_cpu_devices
    from .cli import enable_compilation_cache

    set_cpu_devices(devices)  # before the worker's first JAX operation

    enable_compilation_cache()


def spawn_pool(n_workers: int):
    """A pool of ``n_workers`` spawned local processes (JAX does not survive fork), each set up
    by ``_worker_init``: what ``size --workers`` and ``compare --workers`` run on."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    devices = max(1, available_cores() // max(1, n_workers))
    return ProcessPoolExecutor(n_workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init,
                               initargs=(devices,))


def _execute_local_processes(args, sets, todo, chunk, n_workers, save, bar):
    """Chunks on ``n_workers`` local processes (spawned: JAX does not survive fork).

    Why processes and not threads: two XLA calls on two host threads of one process ran 1.8x
    faster but deadlocked now and then (simulate.host_threads); separate processes share nothing.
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
            futures = {
                pool.submit(run_chunk, args.architecture, sets, t[1], t[3], _solver_kw(args), chunk): k
                for k, t in enumerate(todo)
            }
            for fut in as_completed(futures):
                task = todo[futures[fut]]
                try:
                    rows = fut.result()
                except (InputError, BrokenProcessPool):
                    raise
                except Exception as exc:  # a chunk that breaks: its variants failed, others kept
                    rows = _failed_rows(args, sets, task, f"chunk failed in a worker process: {type(exc).__name__}: {exc}")
                save(task, rows)
                done.add(futures[fut])
                bar.update(1)
    except BrokenProcessPool as exc:
        print(f"effcompare: the worker processes stopped ({exc}); the remaining chunks run in this process",
              file=sys.stderr)
    return [t for k, t in enumerate(todo) if k not in done]


def _failed_rows(args, sets, task, reason):
    from .study import EXTRA_COLUMNS, SUMMARY_COLUMNS

    n = len(next(iter(task[3].values())))
    row = {k: float("nan") for k in SUMMARY_COLUMNS + EXTRA_COLUMNS}
    row.update(architecture=args.architecture, cycle=task[0], variant=0, status="failed", reason=reason)
    return [dict(row) for _ in range(n)]


def refine(arch_ref: str, sets: dict, axes: dict, best: dict, cycle_refs: list[str], weights: dict, solver: dict,
           *, maxiter: int = 12, penalty: float = 200.0) -> dict:
    """Continuous optimum near the best grid point: jax.jacfwd through the simulation.

    Minimise the weighted fuel due to steering [g] + penalty * sum(max(0, g_i)^2) over the swept
    (continuous) parameters, g_i the normalised constraint violations (tracking error over its
    requirement, low pressure under its minimum, peak pressure over the relief opening), with
    scipy's L-BFGS-B inside the grid's bounds. Forward-mode derivatives: a handful of parameters
    against thousands of steps, so (1 + n) forward passes beat a reverse pass that stores every step.
    The result is simulated again through the ordinary path and checked against every constraint.
    """
    import jax
    import jax.numpy as jnp
    from scipy.optimize import minimize

    from . import study
    from .simulate import CycleArrays, SolverOptions, jit, simulate

    paths = list(axes)
    lo = np.array([axes[k].min() for k in paths])
    hi = np.array([axes[k].max() for k in paths])
    x_best = np.array([best["_internal"][k] for k in paths])
    scale = np.where(x_best != 0, np.abs(x_best), 1.0)
    # the gradient goes through the fixed-step solver (at the sweep's --dt): its result is a smooth
    # function of the parameters, where the adaptive step sequence is piecewise; the refined
    # design is then checked with the sweep's own solver
    check = SolverOptions(**{**solver, "record": False})
    opts = dataclasses.replace(check, method="fixed")
    cases = [study.resolve_case(arch_ref, c, sets) for c in cycle_refs]
    ps = cases[0].paramset
    track_lim = math.degrees(ps.value("requirement.tracking_max"))
    low_min = ps.value("requirement.low_pressure_min") if "requirement.low_pressure_min" in ps.params else None
    relief = (ps.value("relief.cracking") + ps.value("low_pressure.relief_cracking")) if "relief.cracking" in ps.params else None
    multi = len(cases) > 1

    def terms(xn):
        x = xn * scale
        fuel, viol = 0.0, 0.0
        for case in cases:
            n_out, per, _ = opts.grid(case.cycle.duration)
            p = case.paramset.tree().replace_paths({k: x[i] for i, k in enumerate(paths)})
            out = simulate(case.arch, case.mechanics, opts, n_out, per, p, CycleArrays.from_cycle(case.cycle))
            f = out["integrals"]["fuel_steering"] * 1e3
            if multi:
                f = f * weights[case.cycle.name] * 3600.0 / case.cycle.duration
            fuel = fuel + f
            ext = out["extrema"]
            g = [ext["tracking_max"] / track_lim - 1.0]
            if low_min:
                g.append(1.0 - (-ext["min_low_pressure"]) / low_min)
            if relief:
                g.append(ext["peak_pressure"] / relief - 1.0)
            viol = viol + sum(jnp.maximum(gi, 0.0) ** 2 for gi in g)
        return fuel, viol

    def objective(xn):
        fuel, viol = terms(xn)
        return fuel + penalty * viol

    val = jit(objective)
    grad = jit(jax.jacfwd(objective))
    history = []

    def fun(xn):
        v, g = float(val(jnp.asarray(xn))), np.asarray(grad(jnp.asarray(xn)))
        history.append((xn.tolist(), v))
        return v, g

    x0 = x_best / scale
    grid_obj = float(val(jnp.asarray(x0)))
    res = minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=list(zip(lo / scale, hi / scale)),
                   options={"maxiter": maxiter})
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
        "iterations": int(res.nit),
        "evaluations": len(history),
        "message": str(res.message),
        "better_than_grid": bool(feasible and res.fun <= grid_obj + 1e-12),
    }
