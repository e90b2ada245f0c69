#!/usr/bin/env python
"""Benchmark: effcompare's vmapped sweep against a one-variant-at-a-time scipy loop.

What it measures, in one run on this machine (see benchmarks/README.md for how to read it):

* effcompare: ``dc_pump`` on ``static_loading``, a grid of variants (pump.displacement
  14..26 cm^3/rev x charge_pump.displacement 4..10 cm^3/rev) run as ONE vmapped, jitted call for
  N = 1, 16, 256, 1024, 4096 (``--quick``: 1, 16). Each N runs in its own fresh Python
  process, so its JIT compile (trace + lower, then XLA compile) is timed apart from the run
  and its peak memory is its own: the process peak RSS (``ru_maxrss``, includes the compiler),
  and the peak during the run alone (VmHWM reset through /proc/self/clear_refs before the run),
  plus XLA's own buffer accounting (``compiled.memory_analysis()``).
* scipy: the same equations (``effcompare.solver._system``, energy integrals as quadrature
  states, exact jax.jacfwd Jacobian) through ``scipy.integrate.solve_ivp``, one variant at a
  time on a sample of the variants, four ways: LSODA and Radau restarted at every cycle row (the
  approach of ``tests/reference.py``), and both over the whole cycle in one call (``*_whole``;
  ``--quick``: these two only, on the rungs 1e-2, 3e-3, 1e-3).
  Each one's tolerance is its FASTEST rung of 3e-2, 1e-2, ... 1e-8 (rtol, and atol = rtol x
  state scale) at which the cycle shaft energy of every sampled variant agrees with
  effcompare's within 0.5 % (``scipy_study``). The loop's cost is linear in the variant count
  (variants are independent solves), so the loop time for N variants is N x the mean
  per-variant time on the sample.
* the N = 1024 grid (quick: 16) on one process per core at once (``run_parts``: what
  ``effcompare size --workers 2`` does on 2 cores, each process with cores / processes CPU
  devices). The headline is the path ``size --workers auto`` takes: one process, its batch split
  over one CPU device per core (``solver.batch_devices``); the processes'
  ratio is kept beside it.
* linearity in cycle length (N = 256, quick 16, on the first half of static_loading, run in the
  same process by the whole cycle's compiled program: padded, it holds its end state), and the
  speed knobs at N = 64 (full run only), each against the default (adaptive RODAS4 crossing the
  cycle rows under error control, steps at most 50 ms, one vmapped call): the alternatives (the
  table's slope as command rate with steps on every row and at most 20 ms; landing on the rows;
  a 20 ms cap; landing on every output sample too; adaptive ROS2; ROS2 at a fixed 0.5 ms step),
  no step cap, the RODAS3 scheme, two host threads
  (experimental), a looser and a tighter tolerance (with the
  shaft-energy change they cost), float32 (experimental, with the shaft-energy change it costs),
  XLA CPU single-threading flags, and the default once more after them (the drift over the knobs).
* the headline grid on one process and the best scipy method on the sampled variants in turns
  (``paired_study``: 3 pairs, one compiled program reused): each pair's ratio is free of the
  drift between the phases; their median and range (``summary.speedup_vs_scipy_paired_*``).
* the machine's own speed, probed between the phases (``speed_probe``: fixed Python, scipy and
  XLA workloads): how far it moved during the run, and the headline rescaled to the run's median
  speed with the band a rerun is expected in (``summary.machine_speed_noise``).
* every timing carries os.getloadavg() next to it, and CPU seconds (user + system, all threads)
  beside the wall seconds; and the code it measured (git HEAD, uncommitted model changes, a
  hash of the model's files at the start, the end and in every child process).

The largest sweep (N = 4096, about 13 min on 2 cores) runs after the others, only if the rate at
N = 1024 says it fits what is left of ``--budget`` (default 1440 s), then the knobs; a skipped
size can be measured later and merged with ``--add-n 4096``.

Writes ``benchmark.json`` and ``time_per_variant.png`` under ``--out`` (default
benchmarks/results/). Last stdout line: ``speedup_vs_scipy=<ratio>``, the best scipy method's
per-variant wall time over effcompare's per-variant run time (compile excluded: it is reported
apart) at N = 1024 as ``size --workers auto`` runs it (one process, split over the devices;
``--quick``: at the largest N measured, marked so in the JSON); the processes' ratio is printed
and stored beside it.

Nothing here is asserted: the targets are written next to the measured figures.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
import warnings
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

ARCH = "dc_pump"
CYCLE = "static_loading"
PUMP_RANGE = (14.0, 26.0)  # cm^3/rev
CHARGE_RANGE = (4.0, 10.0)  # cm^3/rev
LINEARITY_FRACTION = 0.5  # the part of the cycle the cycle-length figure runs
ENERGY_TOL = 5e-3  # scipy vs effcompare shaft energy, relative
RTOL_LADDER = (3e-2, 1e-2, 3e-3, 1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8)
SCIPY_METHODS = ("LSODA", "Radau", "LSODA_whole", "Radau_whole")
QUICK_SCIPY_METHODS = ("LSODA_whole", "Radau_whole")
TARGETS = {
    "per_variant_speedup_at_1024_min": 300.0,
    "jit_compile_s_max": 30.0,
    "memory": "linear in variants",
    "cost": "linear in cycle length",
}
# child environment: never a persistent compilation cache (the compile is what we time)
_CACHE_ENV = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
              "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES")
XLA_SINGLE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


class _Skipped(Exception):
    pass


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def variant_grid(n: int):
    """N variants as a side x side grid (cm^3/rev): pump-major order. N = 1: the grid centre."""
    import numpy as np

    side = int(round(math.sqrt(n)))
    if side * side != n:
        raise ValueError(f"N = {n} is not a square")
    if side == 1:
        pumps, charges = np.array([sum(PUMP_RANGE) / 2]), np.array([sum(CHARGE_RANGE) / 2])
    else:
        pumps, charges = np.linspace(*PUMP_RANGE, side), np.linspace(*CHARGE_RANGE, side)
    P, C = np.meshgrid(pumps, charges, indexing="ij")
    return P.ravel(), C.ravel()


def code_state(exclude: tuple[str, ...] = ("effcompare/report/",)) -> dict:
    """What code the figures belong to: git HEAD, uncommitted changes, and a hash of the model's files.

    The hash covers effcompare/ (*.py, less ``exclude``: by default the report package, which the
    sweep never imports), architectures/ and duty_cycles/ (parameters and cycles) and
    tests/reference.py; it is taken at the start and end of the run and at the start of every
    child, so a tree that changed under a running benchmark shows (``code_consistent``).
    """
    import hashlib

    h = hashlib.sha256()
    files = sorted([*REPO.glob("effcompare/**/*.py"), *REPO.glob("architectures/**/*"),
                    *REPO.glob("duty_cycles/*"), REPO / "tests" / "reference.py"])
    for f in files:
        if f.is_file() and not any(str(f.relative_to(REPO)).startswith(x) for x in exclude):
            h.update(str(f.relative_to(REPO)).encode())
            h.update(f.read_bytes())

    def git(*a):
        try:
            return subprocess.run(["git", *a], cwd=str(REPO), capture_output=True, text=True, timeout=20).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    # the same paths as the hash (an uncommitted change to the excluded report package is not a
    # model change)
    dirty = git("status", "--porcelain", "--", "effcompare", "architectures", "duty_cycles", "tests/reference.py",
                *(f":(exclude){x}" for x in exclude))
    return {"git_head": git("rev-parse", "--short", "HEAD"), "git_dirty": dirty.splitlines(),
            "model_files_sha256": h.hexdigest()[:16]}


def cm3rev_to_si(x):
    return x * 1e-6 / (2 * math.pi)


def make_cycle(fraction: float = 1.0):
    """static_loading, or its first ``fraction`` (a last row interpolated at the cut, as tests do)."""
    import numpy as np

    from effcompare.cycles import resolve_cycle

    c = resolve_cycle(CYCLE)
    if fraction >= 1.0:
        return c
    t_end = c.time[0] + fraction * c.duration
    keep = c.time < t_end - 1e-9
    cut = lambda a: np.append(a[keep], np.interp(t_end, c.time, a))  # noqa: E731
    return dataclasses.replace(
        c, name=f"{c.name}[first {fraction:g}]", time=np.append(c.time[keep], t_end), path=None, sha256="",
        articulation_cmd=cut(c.articulation_cmd), speed=cut(c.speed), engine_speed=cut(c.engine_speed),
        base_torque=cut(c.base_torque), tire_friction=cut(c.tire_friction),
    )


def _rss_mb(field: str) -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith(field + ":"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def _cpu_s() -> float:
    """User + system CPU seconds of this process, all threads."""
    ru = resource.getrusage(resource.RUSAGE_SELF)
    return ru.ru_utime + ru.ru_stime


def _malloc_trim() -> None:
    """Give freed heap (the compiler's) back to the OS, so the run's own peak shows in VmHWM."""
    try:
        import ctypes

        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        pass


def _reset_hwm() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


# --------------------------------------------------------------------------------------------
# child: one effcompare sweep in a fresh process
# --------------------------------------------------------------------------------------------


def _barrier(folder: str, part: int, parts: int, timeout: float = 600.0) -> None:
    """Wait until every one of ``parts`` processes has compiled (a file each in ``folder``)."""
    Path(folder, f"ready.{part}").touch()
    t = time.perf_counter()
    while len(list(Path(folder).glob("ready.*"))) < parts:
        if time.perf_counter() - t > timeout:
            raise RuntimeError("the other benchmark processes did not get ready")
        time.sleep(0.001)


_PROGRAMS: dict = {}  # (variants per part, samples, rows, options) -> the compiled program of this process


def _sweep_once(arch, ps, mech, n, fraction, solver, repeat, return_shaft, threads=None, part=None, barrier=None):
    import jax
    import numpy as np

    from effcompare.params import broadcast_batch
    from effcompare.solver import (
        CycleArrays,
        SolverOptions,
        _compiled,
        batch_devices,
        call_batched,
        chunk_batch,
        host_threads,
        lanes_per_device,
        pad_batch,
        split_batch,
    )

    cyc = make_cycle(fraction)
    full = make_cycle()
    opts = SolverOptions(**{**solver, "record": False})
    threads = host_threads() if threads is None else threads
    # a part of the cycle runs in the whole cycle's program (padded to its rows and samples: the
    # adaptive solver keeps each cycle's own samples and holds its end state for the rest), so the
    # cycle-length figure needs no compile of its own
    n_out, per, h = opts.grid(full.duration if opts.method == "adaptive" else cyc.duration)
    pump, charge = variant_grid(n)
    if part is not None:  # this process's share of the grid: part [i, k] of k equal parts
        i, k = part
        m = n // k
        pump, charge = pump[i * m:(i + 1) * m], charge[i * m:(i + 1) * m]
    # what solver.run does: the batch split over the devices (one per core, EFFCOMPARE_DEVICES)
    # unless host threads split it, and the "auto" linear solver for each device's share
    devices = batch_devices(-(-len(pump) // threads)) if threads == 1 else 1
    # ... in calls of at most MAX_LANES_PER_DEVICE variants per device (chunk_batch)
    opts = opts.for_batch(lanes_per_device(len(pump), devices) if threads == 1 else -(-len(pump) // threads))
    batch, nb = broadcast_batch(
        ps.tree(), {"pump.displacement": cm3rev_to_si(pump), "charge_pump.displacement": cm3rev_to_si(charge)}
    )
    # the whole cycle and the part of it the cycle-length figure runs in the whole's program share
    # the row lookup's shape too (CycleArrays' bins)
    rows = full.time.size if opts.method == "adaptive" else None
    bins = max(CycleArrays.from_cycle(make_cycle(f), rows).bins.shape[0] for f in (1.0, LINEARITY_FRACTION))
    ca = CycleArrays.from_cycle(cyc, rows, bins=bins)
    jax.block_until_ready((batch, ca))
    fn = _compiled(arch, mech, opts, n_out, per, True, devices=devices)
    ld0 = load()
    c0 = _cpu_s()
    t0 = time.perf_counter()
    if threads == 1:  # what effcompare's batched run does (solver.call_batched)
        parts, _ = chunk_batch(batch, devices)
    else:
        parts, _ = split_batch(batch, threads)
        parts = [pad_batch(q, devices) for q in parts]
    key = (int(np.shape(jax.tree_util.tree_leaves(parts[0])[0])[0]), n_out, per, int(ca.time.shape[0]),
           None if ca.bins is None else int(ca.bins.shape[0]), opts, devices)
    reused = key in _PROGRAMS
    if reused:  # compiled by an earlier sweep of this process
        compiled = _PROGRAMS[key]
        t1 = t2 = time.perf_counter()
    else:
        lowered = fn.lower(parts[0], ca)
        t1 = time.perf_counter()
        compiled = _PROGRAMS[key] = lowered.compile()
        t2 = time.perf_counter()
    c2 = _cpu_s()
    mem = {}
    try:
        ma = compiled.memory_analysis()
        for k in (
            "argument_size_in_bytes",
            "output_size_in_bytes",
            "temp_size_in_bytes",
            "generated_code_size_in_bytes",
        ):
            mem[k] = int(getattr(ma, k))
    except Exception as exc:  # not every backend reports it
        mem["error"] = repr(exc)
    _malloc_trim()
    rss_before = _rss_mb("VmRSS")
    hwm_reset = _reset_hwm()
    runs, cpus = [], []
    out = None
    if barrier is not None:
        _barrier(barrier, part[0], part[1])
    t_run_start = time.time()
    for _ in range(repeat):
        c = _cpu_s()
        t = time.perf_counter()
        out = call_batched(fn, batch, ca, threads, compiled=compiled, devices=devices)
        runs.append(time.perf_counter() - t)
        cpus.append(_cpu_s() - c)
    hwm_run = _rss_mb("VmHWM")
    ld1 = load()
    shaft = np.asarray(out["integrals"]["shaft"])
    res = {
        "n": nb,
        "cycle": cyc.name,
        "cycle_fraction": fraction,
        "duration_s": cyc.duration,
        "solver": opts.describe(),
        "threads": threads if threads > 1 else 1,
        "calls_in_sequence": len(parts) if threads == 1 else 1,  # chunk_batch's calls
        "devices": devices,
        "jax_devices_available": len(jax.devices()),
        "variants_per_thread": int(np.shape(jax.tree_util.tree_leaves(parts[0])[0])[0]),  # per call
        "steps": float(np.mean(out["solver"]["steps"][:nb])),
        "attempts": float(np.max(out["solver"]["steps"][:nb] + out["solver"]["rejected"][:nb])),
        "steps_accepted_mean": float(np.mean(out["solver"]["steps"][:nb])),
        "steps_accepted_max": int(np.max(out["solver"]["steps"][:nb])),
        "steps_rejected_mean": float(np.mean(out["solver"]["rejected"][:nb])),
        "mean_step_s": float(cyc.duration / np.mean(out["solver"]["steps"][:nb])),
        "trace_lower_s": t1 - t0,
        "xla_compile_s": t2 - t1,
        "compile_s": t2 - t0,
        "compile_cpu_s": c2 - c0,
        "program_reused": reused,
        "run_s": min(runs),
        "run_s_all": runs,
        "run_cpu_s": cpus[runs.index(min(runs))],
        "run_cpu_per_variant_ms": 1e3 * cpus[runs.index(min(runs))] / nb,
        "run_per_variant_ms": 1e3 * min(runs) / nb,
        "sim_s_per_wall_s": nb * cyc.duration / min(runs),
        "rss_before_run_MB": rss_before,
        "peak_rss_run_MB": hwm_run if hwm_reset else None,
        "run_rss_increment_MB": (hwm_run - rss_before) if hwm_reset else None,
        "xla_memory": mem,  # of one thread's part; every part holds the same
        "all_finite": bool(np.all(np.asarray(out["finite"]))),
        "dtype": str(shaft.dtype),
        "shaft_J_min_max": [float(shaft.min()), float(shaft.max())],
        "load_before": ld0,
        "load_after": ld1,
        "run_epoch_s": [t_run_start, time.time()],
        "part": part,
    }
    if return_shaft:
        res["shaft_J"] = shaft.tolist()
    return res


def child_serve(spec: dict) -> None:
    """The paired measurement's effcompare side: compile once, then one sweep per 'run' line on
    stdin (the program is reused: ``_PROGRAMS``), each answered by a RESULT line."""
    code = code_state()  # before the imports: the code this process runs
    from effcompare.architectures.registry import resolve_architecture
    from effcompare.mechanics import MODELS

    arch, ps = resolve_architecture(ARCH)
    mech = MODELS[make_cycle().mechanics]
    for line in sys.stdin:
        if line.strip() != "run":
            break
        r = _sweep_once(arch, ps, mech, spec["n"], 1.0, {}, 1, False)
        r["code"] = code
        print("RESULT " + json.dumps(r), flush=True)


def child_main(spec: dict) -> None:
    if spec.get("serve"):
        return child_serve(spec)
    code = code_state()  # before the imports: the code this process runs
    t0 = time.perf_counter()
    import jax

    from effcompare.architectures.registry import resolve_architecture
    from effcompare.mechanics import MODELS

    if spec.get("float32"):  # the experimental single-precision knob (see the knobs in main)
        jax.config.update("jax_enable_x64", False)
        warnings.filterwarnings("ignore", message="Explicitly requested dtype")
    arch, ps = resolve_architecture(ARCH)
    if spec.get("set"):  # a knob's parameter overrides (SI values)
        ps = ps.with_overrides(spec["set"], where="si")
    mech = MODELS[make_cycle().mechanics]
    t_import = time.perf_counter() - t0
    rss_import = _rss_mb("VmRSS")
    main = _sweep_once(arch, ps, mech, spec["n"], spec.get("fraction", 1.0), spec.get("solver", {}),
                       spec.get("repeat", 1), spec.get("return_shaft", False), spec.get("threads"),
                       spec.get("part"), spec.get("barrier"))
    main["import_s"] = t_import
    main["code"] = code
    main["rss_after_import_MB"] = rss_import
    # process peak (import + compile + run): read before the extras below raise it
    main["peak_rss_process_MB"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    main["xla_flags"] = os.environ.get("XLA_FLAGS", "")
    main["jax_devices"] = [str(d) for d in jax.devices()]
    extras = []
    for ex in spec.get("extras", []):  # timing only (memory figures of extras are not clean)
        extras.append(_sweep_once(arch, ps, mech, ex["n"], ex.get("fraction", 1.0), ex.get("solver", {}),
                                  ex.get("repeat", 1), ex.get("return_shaft", False), ex.get("threads")))
    print("RESULT " + json.dumps({"main": main, "extras": extras}), flush=True)


def run_child(spec: dict, env_extra: dict | None = None, timeout: float = 1200) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in _CACHE_ENV}
    env.pop("XLA_FLAGS", None)
    env.update(env_extra or {})
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(spec)]
    t = time.perf_counter()
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout, cwd=str(REPO))
    wall = time.perf_counter() - t
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    if p.returncode != 0 or not lines:
        raise RuntimeError(f"child {spec} failed (rc {p.returncode}):\n{p.stderr[-3000:]}")
    res = json.loads(lines[-1][len("RESULT "):])
    res["main"]["process_wall_s"] = wall
    return res


def run_parts(n: int, parts: int, timeout: float = 1200) -> dict:
    """The N-variant grid in ``parts`` equal shares on as many fresh processes at once (what
    ``effcompare size --workers`` does with its chunks): each compiles, all wait for each other,
    then run together. wall = last run end - first run start (the epoch clock of every child)."""
    import tempfile

    env = {k: v for k, v in os.environ.items() if k not in _CACHE_ENV}
    env.pop("XLA_FLAGS", None)
    # the cores shared out among the processes, as effcompare's worker pool does (sizing.spawn_pool)
    env["EFFCOMPARE_DEVICES"] = str(max(1, _cores() // parts))
    with tempfile.TemporaryDirectory() as barrier:
        procs = []
        for i in range(parts):
            spec = {"n": n, "part": [i, parts], "barrier": barrier, "return_shaft": True}
            cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps(spec)]
            procs.append(subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                          cwd=str(REPO)))
        results = []
        try:
            for p in procs:
                out, err = p.communicate(timeout=timeout)
                lines = [ln for ln in out.splitlines() if ln.startswith("RESULT ")]
                if p.returncode != 0 or not lines:
                    raise RuntimeError(f"part failed (rc {p.returncode}):\n{err[-3000:]}")
                results.append(json.loads(lines[-1][len("RESULT "):])["main"])
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
    start = min(r["run_epoch_s"][0] for r in results)
    end = max(r["run_epoch_s"][1] for r in results)
    wall = end - start
    return {
        "n": n, "processes": parts, "variants_per_process": n // parts,
        "linear_solver": results[0]["solver"].get("linear_solver"),
        "run_s": wall, "per_variant_ms": 1e3 * wall / n,
        "run_cpu_s": sum(r["run_cpu_s"] for r in results),
        "per_variant_cpu_ms": 1e3 * sum(r["run_cpu_s"] for r in results) / n,
        "compile_s_each": [r["compile_s"] for r in results],
        "run_s_each": [r["run_s"] for r in results],
        "start_spread_s": max(r["run_epoch_s"][0] for r in results) - start,
        "attempts_each": [r["attempts"] for r in results],
        "peak_rss_process_MB_each": [r["peak_rss_process_MB"] for r in results],
        "shaft_J": [x for r in results for x in r["shaft_J"]],
        "load_after": results[-1]["load_after"],
        "how": (f"{parts} fresh processes, each one vmapped call on its {n // parts} variants (the grid cut in "
                f"{parts} in order); each compiles, waits for the others, then all run at once; run_s = last end - "
                "first start; compile excluded as for one process"),
    }


# --------------------------------------------------------------------------------------------
# scipy: the same right-hand side, one variant at a time
# --------------------------------------------------------------------------------------------


class ScipyLoop:
    """``tests/reference.py``'s solve, with callbacks compiled once for every variant.

    The parameters travel as one traced vector (not closed over), so ``rhs`` and ``jac`` are
    jitted once per process and each variant pays only its integration; the one-off callback
    compile is reported apart (``callback_compile_s``).
    """

    def __init__(self, arch, ps, mech, cycle, whole_only=False):
        import jax
        import jax.numpy as jnp
        import numpy as np

        from effcompare.params import ParamTree
        from effcompare.solver import CycleArrays, _system, inputs_at, model_initial_state
        from tests.reference import _default_integral_scales, _piece, pieces, rate_window

        self.np, self.jnp = np, jnp
        self._scales_fn = _default_integral_scales
        self.arch, self.ps, self.mech, self.cycle = arch, ps, mech, cycle
        self.pkeys = tuple(sorted(ps.params))
        cyc = CycleArrays.from_cycle(cycle)
        self.cyc = cyc
        self.tgrid = np.asarray(cyc.time)
        self.duration = float(self.tgrid[-1])
        self.na = len(arch.state_names)
        pkeys = self.pkeys

        def unpack(pvec):
            return ParamTree({k: pvec[i] for i, k in enumerate(pkeys)})

        def full(y, t, c, pvec):
            return _system(arch, mech, unpack(pvec), c)(y, t)

        def init(pvec):
            p = unpack(pvec)
            inp0 = inputs_at(cyc, jnp.asarray(0.0), p, mech)
            return model_initial_state(arch, mech, p, inp0)

        # tests/reference.py's pieces (between the cycle rows and, with a command-rate window, the
        # rows + the window) and the cycle as the right-hand side sees it inside each
        self.split = pieces(cyc, rate_window(ps.tree()))
        segs = {k: _piece(cyc, k) for k in sorted({k for _, _, k in self.split})}
        self.pieces = [segs[k] for _, _, k in self.split]
        pv0 = self.pvec(ps)
        y0 = jax.eval_shape(init, pv0)
        self.n = n = y0.shape[0]
        aux0 = jax.eval_shape(full, jax.ShapeDtypeStruct((n,), jnp.float64), jnp.asarray(0.0), self.pieces[0], pv0)[1]
        self.keys = keys = tuple(aux0["rates"])
        m = len(keys)

        def rhs(z, t, c, pvec):
            dy, aux = full(z[:n], t, c, pvec)
            return jnp.concatenate([dy, jnp.stack([aux["rates"][k] for k in keys])])

        def jac(z, t, c, pvec):
            jy = jax.jacfwd(lambda y: rhs(jnp.concatenate([y, z[n:]]), t, c, pvec))(z[:n])
            return jnp.concatenate([jy, jnp.zeros((n + m, m), jy.dtype)], axis=1)

        def signals(y, t, pvec):
            _, aux = full(y, t, cyc, pvec)
            return aux["rates"], aux["signals"]["stored_energy_J"]

        t0 = time.perf_counter()
        self.rhs_j, self.jac_j, self.init_j, self.sig_j = jax.jit(rhs), jax.jit(jac), jax.jit(init), jax.jit(signals)
        # compile every callback once (one-off cost, reported apart)
        z0 = jnp.zeros(n + m)
        for c in ((cyc,) if whole_only else (self.pieces[0], cyc)):  # a piece (restarts at the rows), the whole cycle
            jax.block_until_ready(self.rhs_j(z0, 0.0, c, pv0))
            jax.block_until_ready(self.jac_j(z0, 0.0, c, pv0))
        jax.block_until_ready(self.init_j(pv0))
        jax.block_until_ready(self.sig_j(jnp.zeros(n), 0.0, pv0))
        self.callback_compile_s = time.perf_counter() - t0

    def pvec(self, paramset):
        return self.jnp.asarray([paramset.value(k) for k in self.pkeys], dtype=self.jnp.float64)

    def solve(self, pump_cm3, charge_cm3, method, rtol, atol_scale=None, first_step=1e-6, whole=False, max_wall=None):
        """One variant. ``whole``: one solve_ivp over the whole cycle (no restart at the cycle
        rows; the solver meets the kinks of the command as step rejections) instead of the
        piecewise restarts of tests/reference.py."""
        from scipy.integrate import solve_ivp

        np = self.np
        atol_scale = rtol if atol_scale is None else atol_scale
        ps = self.ps.with_overrides({"pump.displacement": cm3rev_to_si(pump_cm3),
                                     "charge_pump.displacement": cm3rev_to_si(charge_cm3)}, where="si")
        pv = self.pvec(ps)
        cpu0 = time.process_time()
        started = time.perf_counter()
        y0 = np.asarray(self.init_j(pv), dtype=float)
        rates0, stored_start = self.sig_j(self.jnp.asarray(y0), 0.0, pv)
        scales = self._scales_fn(self.keys, {k: float(v) for k, v in rates0.items()}, self.duration)
        from effcompare.solver import model_state_scale

        state_scale = np.asarray(model_state_scale(self.arch, self.mech), dtype=float)
        atol = atol_scale * np.concatenate([state_scale, [scales[k] for k in self.keys]])
        z = np.concatenate([y0, np.zeros(len(self.keys))])
        nfev = njev = nlu = 0
        bounds, pieces = [(a, b) for a, b, _ in self.split], self.pieces
        if whole:
            bounds, pieces = [(float(self.tgrid[0]), self.duration)], [self.cyc]
        for k, ((ta, tb), pc) in enumerate(zip(bounds, pieces, strict=True)):
            def fun(t, zz, pc=pc):
                if max_wall is not None and time.perf_counter() - started > max_wall:
                    raise RuntimeError(f"{method} rtol {rtol:g}: stopped after {max_wall:.0f} s (time cap)")
                return np.asarray(self.rhs_j(zz, t, pc, pv))

            jac = lambda t, zz, pc=pc: np.asarray(self.jac_j(zz, t, pc, pv))  # noqa: E731
            kw = {"first_step": min(first_step, tb - ta)} if first_step else {}
            with warnings.catch_warnings():
                warnings.simplefilter("error")  # a solver warning is a failure at this tolerance
                sol = solve_ivp(fun, (ta, tb), z, method=method, rtol=rtol, atol=atol, jac=jac, t_eval=[tb], **kw)
            if not sol.success or sol.t[-1] != tb:
                raise RuntimeError(f"{method} rtol {rtol:g} failed in piece {k}: {sol.message}")
            z = sol.y[:, -1]
            nfev, njev, nlu = nfev + sol.nfev, njev + sol.njev, nlu + sol.nlu
        wall = time.perf_counter() - started
        return {
            "shaft_J": float(z[self.n + self.keys.index("shaft")]),
            "wall_s": wall,
            "cpu_s": time.process_time() - cpu0,
            "nfev": int(nfev), "njev": int(njev), "nlu": int(nlu),
        }


def paired_study(n, loop, name, rtol, sample_idx, pairs, log, timeout=600.0):
    """effcompare's N-variant sweep and the best scipy method on the sampled variants, measured in
    turns (``pairs`` times, the order swapped every other pair), so that each ratio divides two
    timings taken within a minute of each other: the VM's drift over the run (minutes, up to 2x)
    cancels from each pair's ratio, and the pairs' spread is the noise left."""
    env = {k: v for k, v in os.environ.items() if k not in _CACHE_ENV}
    env.pop("XLA_FLAGS", None)
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", json.dumps({"n": n, "serve": True})]
    method, whole = name.split("_")[0], name.endswith("_whole")
    pump, charge = variant_grid(n)
    out = {"n": n, "scipy_method": name, "scipy_rtol": rtol, "scipy_variants": list(map(int, sample_idx)),
           "how": paired_study.__doc__.split("\n\n")[0].replace("\n    ", " "), "pairs": []}
    import tempfile

    # the child's stderr to a file (not a pipe nobody reads, which would block it once full): its
    # tail goes into the error when the child stops without a result
    with tempfile.TemporaryFile("w+") as errf:
        p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=errf, text=True,
                             env=env, cwd=str(REPO))
        started = time.perf_counter()
        try:
            def eff():
                p.stdin.write("run\n")
                p.stdin.flush()
                for line in p.stdout:
                    if line.startswith("RESULT "):
                        return json.loads(line[len("RESULT "):])
                    if time.perf_counter() - started > timeout:
                        break
                errf.seek(0)
                tail = errf.read()[-2000:]
                raise RuntimeError(f"the paired sweep's child stopped without a result (rc {p.poll()}):\n{tail}")

            def sci():
                walls = [loop.solve(pump[i], charge[i], method, rtol, whole=whole)["wall_s"] for i in sample_idx]
                return sum(walls) / len(walls), walls

            first = eff()  # compiles; its run is timed like every other one, but kept apart
            out["compile_s"] = first["compile_s"]
            out["code"] = first["code"]
            for k in range(pairs):
                ld = load()
                if k % 2 == 0:
                    e = eff()
                    sv, walls = sci()
                else:
                    sv, walls = sci()
                    e = eff()
                pv = e["run_s"] / e["n"]
                out["pairs"].append({"order": "effcompare, scipy" if k % 2 == 0 else "scipy, effcompare",
                                     "effcompare_per_variant_ms": 1e3 * pv, "scipy_per_variant_s": sv,
                                     "scipy_walls_s": walls, "ratio": sv / pv, "load": ld})
                log(f"  pair {k + 1}: effcompare {1e3 * pv:.2f} ms/variant, scipy {sv:.2f} s/variant, "
                    f"ratio {sv / pv:.1f}  load {ld}")
        finally:
            try:
                p.stdin.close()
            except OSError:
                pass
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
    ratios = sorted(x["ratio"] for x in out["pairs"])
    if ratios:
        out.update({"ratio_median": statistics.median(ratios), "ratio_min": ratios[0], "ratio_max": ratios[-1]})
    return out


def scipy_study(ref_n, ref_shaft, sample_idx, methods, ladder, log, cap_s=30.0):
    """Tolerance search and per-variant timing for each method on the sampled variants.

    A method is ``LSODA`` or ``Radau`` restarted at every cycle row (as tests/reference.py), or
    ``*_whole``: one solve_ivp over the whole cycle (the solver meets the command's kinks as step
    rejections). The chosen rtol is the FASTEST rung of the ladder at which every sample's shaft
    energy is within ENERGY_TOL of effcompare's: every rung runs on the first sample (loose to
    tight, each solve time-capped at max(cap_s, 3 x the fastest passing so far); the ladder stops
    once a passing rung is 2x slower than the fastest), then the fastest passing rung runs on the
    other samples (a rung failing there gives way to the next fastest). Every attempt is kept.
    """
    from effcompare.architectures.registry import resolve_architecture
    from effcompare.mechanics import MODELS

    arch, ps = resolve_architecture(ARCH)
    cycle = make_cycle()
    loop = ScipyLoop(arch, ps, MODELS[cycle.mechanics], cycle, whole_only=all(m.endswith("_whole") for m in methods))
    pump, charge = variant_grid(ref_n)
    out = {"callback_compile_s": loop.callback_compile_s, "sample_from_N": ref_n,
           "sample_index": list(map(int, sample_idx)), "methods": {}, "time_cap_s": cap_s,
           "selection": "fastest passing rung (see scipy_study's docstring)"}

    for name in methods:
        method, whole = name.split("_")[0], name.endswith("_whole")
        attempts = []

        def one(i, rtol, cap, method=method, whole=whole, attempts=attempts, name=name):
            ld = load()
            try:
                r = loop.solve(pump[i], charge[i], method, rtol, whole=whole, max_wall=cap)
                r["rel_diff"] = r["shaft_J"] / ref_shaft[i] - 1.0
                r["ok"] = abs(r["rel_diff"]) <= ENERGY_TOL
            except (RuntimeError, Warning, ValueError) as exc:  # failure (or time cap) at this tolerance
                r = {"ok": False, "error": str(exc)[:300]}
            r.update({"variant": int(i), "pump_cm3_rev": float(pump[i]), "charge_cm3_rev": float(charge[i]),
                      "rtol": rtol, "load": ld})
            attempts.append(r)
            log(f"  scipy {name} rtol {rtol:g} variant {i}: "
                + (f"{r['wall_s']:.2f} s, shaft {r['shaft_J']:.2f} J ({100 * r['rel_diff']:+.3f} %)"
                   if "shaft_J" in r else r.get("error", "")) + f"  load {ld}")
            return r

        passing, fastest = {}, math.inf
        for rtol in ladder:
            r = one(sample_idx[0], rtol, max(cap_s, 3 * fastest) if math.isfinite(fastest) else cap_s)
            if r["ok"]:
                passing[rtol] = r
                fastest = min(fastest, r["wall_s"])
                if r["wall_s"] > 2 * fastest:
                    break
        chosen, results = None, None
        for rtol in sorted(passing, key=lambda k: passing[k]["wall_s"]):
            res = [passing[rtol]]
            for i in sample_idx[1:]:
                res.append(one(i, rtol, max(cap_s, 5 * passing[rtol]["wall_s"])))
                if not res[-1]["ok"]:
                    break
            if all(r["ok"] for r in res):
                chosen, results = rtol, res
                break
        if chosen is None:
            out["methods"][name] = {"chosen_rtol": None, "whole_interval": whole, "attempts": attempts}
            continue
        walls = [r["wall_s"] for r in results]
        cpus = [r["cpu_s"] for r in results]
        out["methods"][name] = {
            "chosen_rtol": chosen,
            "whole_interval": whole,
            "atol": "rtol x state scale (pressures 1e7 Pa, ...); integrals: rtol x tests/reference.py's typical "
                    "magnitudes",
            "per_variant_s_mean": sum(walls) / len(walls),
            "per_variant_s_min": min(walls),
            "per_variant_s_max": max(walls),
            "per_variant_cpu_s_mean": sum(cpus) / len(cpus),
            "sim_s_per_wall_s": cycle.duration / (sum(walls) / len(walls)),
            "samples": results,
            "attempts": attempts,
        }
    out["_loop"] = loop
    return out


# --------------------------------------------------------------------------------------------
# driver
# --------------------------------------------------------------------------------------------


def speed_probe() -> dict:
    """This machine's speed now, on three fixed workloads (each the best of 3, ~0.1-0.3 s each):
    a pure-Python loop, a small scipy LSODA solve with a numpy right-hand side (interpreter-bound,
    as the scipy loop is) and a jitted vectorised XLA kernel (as the sweep is). Timed between the
    benchmark's phases, they show how far the VM's own speed moved during the run."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    from scipy.integrate import solve_ivp

    from effcompare.solver import jit

    def best(fn):
        ts = []
        for _ in range(3):
            t = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t)
        return min(ts)

    def py():
        s = 0.0
        for i in range(1_500_000):
            s += (i % 7) * 0.5
        return s

    def vdp(t, y, mu=100.0):
        return np.array([y[1], mu * (1.0 - y[0] * y[0]) * y[1] - y[0]])

    def sp():
        return solve_ivp(vdp, (0.0, 3000.0), [2.0, 0.0], method="LSODA", rtol=1e-6, atol=1e-8)

    kern = jit(lambda x: jax.lax.fori_loop(0, 1000, lambda i, v: jnp.tanh(v) * 1.0001 + 0.5 * v * v / (1.0 + v * v), x))
    x0 = jnp.linspace(-1.0, 1.0, 16384)
    kern(x0).block_until_ready()
    return {"epoch_s": time.time(), "python_s": best(py), "scipy_s": best(sp),
            "xla_s": best(lambda: kern(x0).block_until_ready()), "load": load()}


def _memory_gib() -> float | None:
    """Total memory of the machine [GiB], or None where the OS does not say."""
    try:
        return round(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30, 1)
    except (AttributeError, ValueError, OSError):
        return None


def machine_info() -> dict:
    """The machine, described generically (architecture, cores, memory): the figures compare
    across machines of the same description; the CPU's model name is not recorded."""
    import jax
    import scipy

    nproc = os.cpu_count()
    mem = _memory_gib()
    return {
        "nproc": nproc,
        "sched_affinity": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "cpu": f"{platform.machine()}, {nproc} cores" + (f", {mem:g} GiB memory" if mem is not None else ""),
        "memory_GiB": mem,
        "python": platform.python_version(),
        "platform": platform.platform(),
        "jax": jax.__version__,
        "scipy": scipy.__version__,
        "note": "shared machine: every timing carries os.getloadavg() (1, 5, 15 min) next to it",
    }


def linfit(xs, ys):
    n = len(xs)
    mx, my = sum(xs) / n, sum(ys) / n
    sxx = sum((x - mx) ** 2 for x in xs)
    b = sum((x - mx) * (y - my) for x, y in zip(xs, ys, strict=True)) / sxx if sxx else float("nan")
    return my - b * mx, b


def make_plot(path, sweeps, scipy_methods, quick, par=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = [s["n"] for s in sweeps]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.loglog(ns, [s["run_s"] / s["n"] for s in sweeps], "o-", label="effcompare vmap: run / N")
    ax.loglog(
        ns, [(s["run_s"] + s["compile_s"]) / s["n"] for s in sweeps], "s--", label="effcompare: (compile + run) / N"
    )
    if par and par.get("per_variant_ms"):
        ax.loglog([par["n"]], [par["per_variant_ms"] / 1e3], "*", ms=12,
                  label=f"effcompare on {par['processes']} processes at once: run / N")
    best = None
    for name, m in scipy_methods.items():
        if m.get("chosen_rtol") is None:
            continue
        t = m["per_variant_s_mean"]
        ax.axhline(t, ls=":", color="C2" if name == "LSODA" else "C3",
                   label=f"scipy {name} (rtol {m['chosen_rtol']:g}), one variant at a time")
        best = t if best is None else min(best, t)
    if best is not None:
        ax.axhline(best / 300, ls="-.", color="grey", lw=0.8, label="target: best scipy / 300")
    ax.set_xlabel("variants N in one sweep")
    ax.set_ylabel("wall time per variant [s]")
    ax.set_title(f"{ARCH} on {CYCLE}: time per variant" + (" (--quick)" if quick else ""))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick",
        action="store_true",
        help="fewer variants (N = 1, 16; 2 scipy samples, whole-cycle solves on 3 rungs; no knobs): about a minute on "
             "2 cores",
    )
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results"), help="output folder")
    ap.add_argument("--budget", type=float, default=None,
                    help="wall-clock budget [s] (full run default 1440; run it under timeout 1500): the last sweep "
                         "(N = 4096) runs only if the 1024 rate says it fits, then the knobs in what is left")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    ap.add_argument("--dev", action="store_true", help=argparse.SUPPRESS)  # full-run code paths on tiny N
    ap.add_argument("--add-n", type=int, metavar="N",
                    help="run one more sweep size (e.g. 4096 after a run that skipped it for time) and merge it "
                         "into the benchmark.json already in --out; every other figure is kept as it was")
    args = ap.parse_args(argv)
    if args.child:
        child_main(json.loads(args.child))
        return 0
    if args.add_n:
        return add_sweep(args)

    t_start = time.perf_counter()
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    quick = args.quick
    budget = args.budget if args.budget is not None else (600.0 if quick else 1440.0)

    def log(msg):
        print(f"[{time.perf_counter() - t_start:7.1f} s] {msg}", flush=True)

    if quick:  # under a minute: two sizes, the whole-cycle scipy solves on three rungs
        ns_first, n_last, ref_n, lin_n, knob_n = [1, 16], None, 16, 16, None
        ladder = RTOL_LADDER[1:4]
        methods = QUICK_SCIPY_METHODS
    else:
        ns_first, n_last, ref_n, lin_n, knob_n = [1, 16, 256, 1024], 4096, 1024, 256, 64
        ladder = RTOL_LADDER
        methods = SCIPY_METHODS
    if args.dev:
        ns_first, n_last, ref_n, lin_n, knob_n = [1, 4], 16, 4, 4, 4
    side = int(round(math.sqrt(ref_n)))
    # sample: the four corners and the centre of the reference grid (quick: two opposite corners)
    corners = [0, side - 1, side * (side - 1), side * side - 1]
    sample_idx = [0, side * side - 1] if quick else corners + [(side // 2) * side + side // 2]
    sample_idx = list(dict.fromkeys(sample_idx))

    report = {
        "benchmark": "effcompare vmapped sweep vs scipy solve_ivp loop",
        "command": " ".join([Path(sys.executable).name, "benchmarks/bench_sweep.py"] + sys.argv[1:]),
        "mode": "quick" if quick else ("dev (full-run code paths on tiny N: not a result)" if args.dev else "full"),
        "architecture": ARCH,
        "cycle": CYCLE,
        "variants": {"pump.displacement_cm3_rev": PUMP_RANGE, "charge_pump.displacement_cm3_rev": CHARGE_RANGE,
                     "layout": "sqrt(N) x sqrt(N) grid, pump-major; N = 1 is the grid centre (20, 7)"},
        "machine": machine_info(),
        "targets": TARGETS,
        "timing_method": ("effcompare: one vmapped jitted call over all N variants, timed around the compiled "
                          "call with block_until_ready; compile_s = trace+lower + XLA compile, timed apart. "
                          "N <= 4 runs 2-3 times, the minimum is reported. load = os.getloadavg() (1, 5, 15 min), "
                          "which includes this benchmark's own process"),
        "memory_method": ("each N in its own fresh process (subprocess): peak_rss_process_MB = ru_maxrss "
                          "(import + compile + run); peak_rss_run_MB = VmHWM after malloc_trim and a reset through "
                          "/proc/self/clear_refs just before the run, run_rss_increment_MB = that minus the RSS "
                          "before the run; xla_memory = compiled.memory_analysis() (the buffers XLA allocates)"),
        "load_at_start": load(),
        "code_at_start": code_state(),
        "machine_speed": {"how": speed_probe.__doc__.split("\n\n")[0].replace("\n    ", " "), "samples": []},
    }
    json_path = out_dir / "benchmark.json"

    def save():
        json_path.write_text(json.dumps(report, indent=2, default=float))

    def left():
        return budget - (time.perf_counter() - t_start)

    sweeps = []

    def probe(at):
        sample = {"at": at, **speed_probe()}
        report["machine_speed"]["samples"].append(sample)
        log(f"machine speed probe ({at}): python {sample['python_s']:.3f} s, scipy {sample['scipy_s']:.3f} s, "
            f"XLA {sample['xla_s']:.3f} s  load {sample['load']}")
        save()

    probe("start")

    def do_sweep(n, extras=(), timeout=1200):
        spec = {"n": n, "repeat": (2 if quick else 3) if n <= 4 else 1, "return_shaft": n in (ref_n, lin_n, knob_n),
                "extras": list(extras)}
        log(f"effcompare N = {n} (fresh process)  load {load()}")
        r = run_child(spec, timeout=timeout)
        s = r["main"]
        s["extras"] = r["extras"]
        sweeps.append(s)
        sweeps.sort(key=lambda x: x["n"])
        log(f"  compile {s['compile_s']:.2f} s, run {s['run_s']:.3f} s, {s['run_per_variant_ms']:.2f} ms/variant, "
            f"peak RSS {s['peak_rss_process_MB']:.0f} MB (run +{s['run_rss_increment_MB']:.1f} MB), "
            f"{s['sim_s_per_wall_s']:.1f} sim-s/wall-s  load {s['load_after']}")
        report["effcompare"] = [{k: v for k, v in x.items() if k not in ("shaft_J", "extras")} for x in sweeps]
        save()
        return s

    # ---- effcompare sweeps, one fresh process per N (the largest N runs last, see below) ----
    for n in ns_first:
        do_sweep(n, extras=[{"n": lin_n, "fraction": LINEARITY_FRACTION}] if n == lin_n else [])
    by_n = {s["n"]: s for s in sweeps}
    probe("after_sweeps")

    # ---- the headline size on one process per core (effcompare size --workers auto) ----
    cores = _cores()
    if quick:
        report["processes"] = {"skipped": "--quick: one process only (the processes' own compiles would double its "
                                          "time); the full run measures N = 1024 on one process per core"}
    elif cores > 1:
        log(f"effcompare N = {ref_n} on {cores} processes at once  load {load()}")
        try:
            par = run_parts(ref_n, cores, timeout=max(120, left()))
            mism = max(abs(a / b - 1.0) for a, b in zip(par["shaft_J"], by_n[ref_n]["shaft_J"], strict=True))
            par["shaft_max_rel_diff_vs_one_process"] = mism
            par.pop("shaft_J")
            log(f"  run {par['run_s']:.2f} s, {par['per_variant_ms']:.2f} ms/variant (one process: "
                f"{by_n[ref_n]['run_per_variant_ms']:.2f}), start spread {par['start_spread_s']:.3f} s, "
                f"shaft vs one process {mism:.1e}  load {par['load_after']}")
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            par = {"n": ref_n, "processes": cores, "error": str(exc)[-500:]}
        report["processes"] = par
        save()
        probe("after_processes")

    # ---- cost linear in cycle length ----
    log(f"cycle-length linearity at N = {lin_n}  load {load()}")
    half = by_n[lin_n]["extras"][0]  # in the same process and program as the whole cycle
    full_ = by_n[lin_n]
    report["cycle_length_linearity"] = {
        "n": lin_n,
        "full": {
            "duration_s": full_["duration_s"],
            "steps": full_["steps"],
            "attempts": full_["attempts"],
            "run_s": full_["run_s"],
            "run_cpu_s": full_["run_cpu_s"],
            "compile_s": full_["compile_s"],
            "load": full_["load_after"],
        },
        "half": {
            "duration_s": half["duration_s"],
            "steps": half["steps"],
            "attempts": half["attempts"],
            "run_s": half["run_s"],
            "run_cpu_s": half["run_cpu_s"],
            "compile_s": half["compile_s"],
            "load": half["load_after"],
        },
        "run_ratio_full_over_half": full_["run_s"] / half["run_s"],
        "run_cpu_ratio_full_over_half": full_["run_cpu_s"] / half["run_cpu_s"],
        "steps_ratio": full_["steps"] / half["steps"],
        "attempts_ratio": full_["attempts"] / half["attempts"],
        "duration_ratio": full_["duration_s"] / half["duration_s"],
        "note": "the adaptive step follows the cycle's content, so the cost is linear in the steps taken "
                "(accepted + rejected: attempts_ratio), and in cycle length where the content repeats; "
                "linear means run_ratio ~ attempts_ratio. Compile time does not grow with the cycle (the "
                "step is one loop body)",
    }
    log(
        f"  full {full_['run_s']:.2f} s vs half {half['run_s']:.2f} s (steps ratio "
        f"{full_['steps'] / half['steps']:.2f}, attempts ratio {full_['attempts'] / half['attempts']:.2f})  load "
        f"{half['load_after']}"
    )
    save()

    # ---- scipy loop ----
    ref_shaft = by_n[ref_n]["shaft_J"]
    log(f"scipy loop on {len(sample_idx)} variants of the N = {ref_n} grid  load {load()}")
    sc = scipy_study(ref_n, ref_shaft, sample_idx, methods, ladder, log, cap_s=5.0 if quick else 30.0)
    if quick:
        sc["quick_note"] = ("--quick solves the whole cycle only (LSODA_whole, Radau_whole: the fastest ways in the "
                            "full run); the full run adds the solves restarted at every cycle row")
    loop = sc.pop("_loop")
    log(f"  callbacks compiled in {sc['callback_compile_s']:.2f} s")
    pump, charge = variant_grid(ref_n)
    if not quick and sc["methods"].get("LSODA", {}).get("chosen_rtol"):
        i = sample_idx[0]
        rtol = sc["methods"]["LSODA"]["chosen_rtol"]
        mine = next(r for r in sc["methods"]["LSODA"]["samples"] if r["variant"] == i)
        # (a) this loop against tests/reference.py itself (which re-jits its callbacks every call)
        from tests.reference import reference_solve

        ps_i = loop.ps.with_overrides({"pump.displacement": cm3rev_to_si(pump[i]),
                                       "charge_pump.displacement": cm3rev_to_si(charge[i])}, where="si")
        ld = load()
        t = time.perf_counter()
        rr = reference_solve(loop.arch, loop.mech, ps_i.tree(), loop.cycle, rtol=rtol, atol_scale=rtol, method="LSODA")
        sc["crosscheck_tests_reference"] = {
            "variant": int(i), "method": "LSODA", "rtol": rtol,
            "reference_solve_shaft_J": rr["integrals"]["shaft"], "this_loop_shaft_J": mine["shaft_J"],
            "rel_diff": mine["shaft_J"] / rr["integrals"]["shaft"] - 1.0,
            "reference_solve_wall_s": time.perf_counter() - t, "this_loop_wall_s": mine["wall_s"],
            "note": "reference_solve closes over the parameters, so it re-jits its callbacks on every call "
                    "(its wall includes that compile); this loop compiles them once", "load": ld}
        log(f"  crosscheck vs tests/reference.py: rel diff {sc['crosscheck_tests_reference']['rel_diff']:.2e}")
    sc["loop_cost"] = ("linear in N: the loop solves variants independently, one after another, so the loop "
                       "time for N variants is N x per_variant_s (measured on the sample, extrapolated)")
    report["scipy"] = sc
    save()
    probe("after_scipy")

    # ---- the same ratio measured in turns (paired): the drift between the phases cancels ----
    best_ok = {k: m for k, m in sc["methods"].items() if m.get("chosen_rtol") is not None}
    if quick:
        report["paired"] = {"skipped": "--quick: no paired measurement (its own compile and 3 more sweeps would double "
                                       "the run); the full run measures it at N = 1024"}
    elif best_ok:
        bname = min(best_ok, key=lambda k: best_ok[k]["per_variant_s_mean"])
        pairs = 3
        need = pairs * (by_n[ref_n]["run_s"] + len(sample_idx) * best_ok[bname]["per_variant_s_mean"]) \
            + by_n[ref_n]["run_s"] + 2 * by_n[ref_n]["compile_s"] + 30
        if left() < need:
            report["paired"] = {"skipped": f"budget: {left():.0f} s left, about {need:.0f} s needed"}
        else:
            log(f"paired: effcompare N = {ref_n} and scipy {bname} in turns, {pairs} pairs  load {load()}")
            try:
                report["paired"] = paired_study(ref_n, loop, bname, best_ok[bname]["chosen_rtol"], sample_idx,
                                                pairs, log, timeout=max(120, left()))
            except (RuntimeError, OSError) as exc:
                report["paired"] = {"error": str(exc)[-500:]}
        save()
        probe("after_paired")

    # ---- the largest sweep, in what is left of the budget (the speed knobs come after it) ----
    if n_last is not None:
        est = sweeps[-1]["run_s"] / sweeps[-1]["n"] * n_last + 60  # from the largest N so far
        if left() < max(120.0, est):
            report["skipped_sweeps"] = {str(n_last): f"budget: {left():.0f} s left, about {est:.0f} s needed"}
            log(f"skipping N = {n_last}: {left():.0f} s left of the budget, about {est:.0f} s needed")
        else:
            try:
                do_sweep(n_last, timeout=max(60, left() - 20))
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                report["skipped_sweeps"] = {str(n_last): f"did not finish in the budget ({str(exc)[-300:]})"}
                log(f"N = {n_last} did not finish: {str(exc)[-200:]}")
    by_n = {s["n"]: s for s in sweeps}
    if n_last is not None and str(n_last) not in report.get("skipped_sweeps", {}):
        probe("after_largest")

    # ---- speed knobs ----
    knobs = {}
    if quick:
        knobs["skipped"] = "--quick measures no knobs (each needs its own compile); the full run does"
    else:
        if knob_n in by_n:
            base = by_n[knob_n]
        else:  # the knobs' own baseline: default settings at knob_n, in a fresh process
            log(f"knob baseline (default settings) at N = {knob_n}  load {load()}")
            base = run_child({"n": knob_n, "return_shaft": True}, timeout=max(60, left()))["main"]
        knobs.update(
            {
                "n": knob_n,
                "baseline": {
                    "solver": base["solver"],
                    "threads": base["threads"],
                    "run_s": base["run_s"],
                    "steps_accepted_mean": base["steps_accepted_mean"],
                    "compile_s": base["compile_s"],
                    "load": base["load_after"],
                },
            }
        )
        shaft0 = base["shaft_J"]
        need = 1.5 * (base["compile_s"] + base["run_s"] + base["import_s"]) + 20

        def no_time(name):
            if left() > need:
                return False
            knobs[name] = f"skipped: {left():.0f} s left of the budget, about {need:.0f} s needed"
            log(f"skipping knob {name}: {knobs[name]}")
            return True

        # what each alternative costs or buys against the default, one at a time, and the accuracy knob
        variants = {
            "staircase_rate": (
                {"set": {"control.rate_window": 0.0}, "solver": {"land_on_rows": True, "max_step": 0.02}},
                "the table's slope as command rate (control.rate_window = 0: a staircase "
                "that jumps at every row), steps on every cycle row, at most 20 ms long (a "
                "model change as well as a solver one: the shaft change is the model's)",
            ),
            "land_on_rows": (
                {"solver": {"land_on_rows": True}},
                "steps land on every cycle row (the continuous command rate kinks there and at the rows + 20 ms)",
            ),
            "max_step_20ms": ({"solver": {"max_step": 0.02}}, "steps at most 20 ms long"),
            "land_on_samples": (
                {"solver": {"land_on_samples": True}},
                "steps land on every 10 ms output sample too, "
                "not only on the cycle rows (more steps: a natural step between 10 and 20 ms "
                "became 10 ms, one of 7 ms two steps, 7 and 3 ms)",
            ),
            "no_max_step": (
                {"solver": {"max_step": 1e9}},
                "no cap on the step (default 50 ms); one variant at a time on dc_pump short_loading "
                "0.033 % off a rtol 1e-7 solve where the 50 ms cap gives 0.0035 %",
            ),
            "ros2": (
                {"solver": {"scheme": "ros2"}},
                "ROS2 (order 2, trapezoidal rule for the integrals) at the "
                "same rtol = atol = 1e-3: 2.4x the attempts, ten times the energy error on most cycles "
                "(solver.py's docstring)",
            ),
            "rodas3": (
                {"solver": {"scheme": "rodas3"}},
                "RODAS3 (order 3, Simpson's rule for the integrals) at the same rtol = atol = 1e-3: fewer "
                "steps, but less accurate on small states (solver.py's docstring)",
            ),
            "fixed_step_0.5ms": (
                {"solver": {"method": "fixed"}},
                "ROS2 at a fixed 0.5 ms step (same LU, same single call)",
            ),
            "one_device": (
                {"env": {"EFFCOMPARE_DEVICES": "1"}},
                "one CPU device: the whole batch in one vmapped loop on one device (the default "
                "splits the batch over one device per core, each share in its own loop at the "
                "same time: jax.shard_map, solver._compiled)",
            ),
            "host_threads_2_experimental": (
                {"threads": 2},
                "EFFCOMPARE_THREADS=2: the batch in two parts on two host threads "
                "(deadlocks now and then: a 150 s timeout records it)",
            ),
            "rtol_3e-3": ({"solver": {"rtol": 3e-3, "atol": 3e-3}}, "looser error control: speed against accuracy"),
            "rtol_1e-4": ({"solver": {"rtol": 1e-4, "atol": 1e-4}}, "tighter error control"),
            "float32": (
                {"float32": True},
                "EXPERIMENTAL, benchmark only: the whole program in single precision (jax_enable_x64 "
                "switched off in the child after effcompare's import: every array float32, no float64 "
                "left in the program), same solver settings; the linear solves' residual check at 64 eps "
                "(effcompare/linalg.py)",
            ),
        }
        for name, (extra, what) in variants.items():
            if no_time(name):
                continue
            log(f"knob {name} at N = {knob_n}  load {load()}")
            try:
                spec = {k: v for k, v in extra.items() if k != "env"}
                r = run_child({"n": knob_n, "return_shaft": True, **spec}, env_extra=extra.get("env"),
                              timeout=min(150, max(60, left())) if "threads" in extra else max(60, left()))["main"]
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                knobs[name] = {"error": str(exc)[-500:]}
                continue
            rel = [a / b - 1.0 for a, b in zip(r["shaft_J"], shaft0, strict=True)]
            knobs[name] = {
                "what": what,
                "spec": extra,
                "solver": r["solver"],
                "threads": r["threads"],
                "devices": r.get("devices"),
                "steps_accepted_mean": r["steps_accepted_mean"],
                "steps_rejected_mean": r["steps_rejected_mean"],
                "run_s": r["run_s"],
                "compile_s": r["compile_s"],
                "default_over_this_run_time": r["run_s"] / base["run_s"],
                "speedup_vs_default": base["run_s"] / r["run_s"],
                "shaft_rel_change_vs_default_max_abs": max(abs(x) for x in rel),
                "shaft_rel_change_vs_default_mean": sum(rel) / len(rel),
                "all_finite": r["all_finite"],
                "dtype": r.get("dtype"),
                "load": r["load_after"],
            }
            log(f"  run {r['run_s']:.2f} s (default {base['run_s']:.2f} s), shaft change max "
                f"{100 * knobs[name]['shaft_rel_change_vs_default_max_abs']:.4f} %  load {r['load_after']}")
            save()
        try:
            if no_time("xla_single_thread"):
                raise _Skipped
            log(f"knob XLA_FLAGS='{XLA_SINGLE_THREAD}' at N = {knob_n}  load {load()}")
            r = run_child({"n": knob_n}, env_extra={"XLA_FLAGS": XLA_SINGLE_THREAD}, timeout=max(60, left()))["main"]
            knobs["xla_single_thread"] = {"XLA_FLAGS": XLA_SINGLE_THREAD, "run_s": r["run_s"],
                                          "compile_s": r["compile_s"], "speedup_vs_default": base["run_s"] / r["run_s"],
                                          "load": r["load_after"]}
            log(f"  run {r['run_s']:.2f} s (default {base['run_s']:.2f} s)  load {r['load_after']}")
        except _Skipped:
            pass
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            knobs["xla_single_thread"] = {"XLA_FLAGS": XLA_SINGLE_THREAD, "error": str(exc)[-500:]}
        # the default once more, after the knobs: each knob is timed against a baseline run minutes
        # earlier, and the VM's speed drifts; this rerun shows by how much over the knobs' span
        if not no_time("baseline_rerun"):
            log(f"knob baseline again (default settings) at N = {knob_n}  load {load()}")
            try:
                r = run_child({"n": knob_n, "return_shaft": True}, timeout=max(60, left()))["main"]
                knobs["baseline_rerun"] = {
                    "run_s": r["run_s"], "compile_s": r["compile_s"], "load": r["load_after"],
                    "first_over_rerun_run_time": base["run_s"] / r["run_s"],
                    "shaft_identical": r["shaft_J"] == shaft0,
                    "note": "the same default program after the knobs: its run time against the first baseline's "
                            "is the drift over the knobs' span, the noise on every speedup_vs_default above"}
                log(f"  run {r['run_s']:.2f} s (first {base['run_s']:.2f} s)  load {r['load_after']}")
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                knobs["baseline_rerun"] = {"error": str(exc)[-500:]}
        probe("after_knobs")
    report["speed_knobs"] = knobs
    save()

    # ---- energies side by side, then the summary ----
    ok = {k: m for k, m in sc["methods"].items() if m.get("chosen_rtol") is not None}
    energies = []
    for i in sample_idx:
        e = {"variant": int(i), "pump_cm3_rev": float(pump[i]), "charge_cm3_rev": float(charge[i]),
             "effcompare_shaft_J": ref_shaft[i]}
        for k, m in ok.items():
            smp = next((r for r in m["samples"] if r["variant"] == i), None)
            if smp:
                e[f"{k}_shaft_J"] = smp["shaft_J"]
                e[f"{k}_rel_diff"] = smp["rel_diff"]
        energies.append(e)
    return finalize(report, sweeps, sc, energies, quick, out_dir, t_start)


def add_sweep(args) -> int:
    """``--add-n N``: one more effcompare sweep, merged into an existing benchmark.json."""
    t_start = time.perf_counter()
    out_dir = Path(args.out)
    report = json.loads((out_dir / "benchmark.json").read_text())
    n = args.add_n
    ld = load()
    print(f"effcompare N = {n} (fresh process), added to {out_dir / 'benchmark.json'}  load {ld}", flush=True)
    timeout = args.budget if args.budget is not None else 1400.0
    s = run_child({"n": n, "repeat": 1}, timeout=timeout)["main"]
    print(
        f"  compile {s['compile_s']:.2f} s, run {s['run_s']:.3f} s, {s['run_per_variant_ms']:.2f} ms/variant, "
        f"peak RSS {s['peak_rss_process_MB']:.0f} MB (run +{s['run_rss_increment_MB']:.1f} MB)  load {s['load_after']}",
        flush=True,
    )
    s["added_later"] = {"command": " ".join([Path(sys.executable).name, "benchmarks/bench_sweep.py"] + sys.argv[1:]),
                        "load_before": ld}
    sweeps = [x for x in report["effcompare"] if x["n"] != n] + [s]
    sweeps.sort(key=lambda x: x["n"])
    report["effcompare"] = sweeps
    skipped = report.get("skipped_sweeps", {})
    if str(n) in skipped:
        report.setdefault("skipped_then_added", {})[str(n)] = skipped.pop(str(n))
    report.setdefault("total_wall_s_before_additions", report.get("total_wall_s", 0.0))
    return finalize(report, sweeps, report["scipy"], report["summary"]["energies_side_by_side"],
                    report["mode"] == "quick", out_dir, t_start)


def speed_noise(ms, ratio, eff_from, eff_to, scipy_to):
    """How far the machine's speed moved during the run (``speed_probe`` between the phases), and
    the headline ratio with each side rescaled to the run's median speed: the effcompare sweep by
    the XLA probe around it (``eff_from`` .. ``eff_to``), the scipy loop by the scipy probe around
    it (``eff_to`` .. ``scipy_to``)."""
    samples = (ms or {}).get("samples") or []
    if len(samples) < 2:
        return {"note": "no machine-speed probes in this run (a benchmark.json from before they were added)"}
    at = {x["at"]: x for x in samples}
    out = {"probes": len(samples)}
    for k in ("python_s", "scipy_s", "xla_s"):
        v = [x[k] for x in samples]
        out[f"{k[:-2]}_spread"] = max(v) / min(v)
    med = {k: statistics.median(x[k] for x in samples) for k in ("scipy_s", "xla_s")}
    if all(a in at for a in (eff_from, eff_to, scipy_to)) and ratio == ratio:
        # a phase that ran slow (probe time above the median) took longer than it would at the median
        # speed: effcompare's time scales by med / probe, and so does scipy's
        x_eff = 0.5 * (at[eff_from]["xla_s"] + at[eff_to]["xla_s"])
        s_sci = 0.5 * (at[eff_to]["scipy_s"] + at[scipy_to]["scipy_s"])
        norm = ratio * (med["scipy_s"] / s_sci) / (med["xla_s"] / x_eff)
        band = max(out["scipy_spread"], out["xla_spread"])
        out.update({
            "speedup_vs_scipy_at_median_speed": norm,
            "rerun_band": [norm / band, norm * band],
            "note": ("spread = slowest / fastest probe over the run (1.0: a steady machine). The headline ratio "
                     "divides a scipy phase's time by an effcompare phase's measured minutes apart: rescaled to "
                     "the run's median machine speed it is speedup_vs_scipy_at_median_speed; a rerun on this VM "
                     "is expected within rerun_band (that figure x / the larger spread)"),
        })
    return out


def finalize(report, sweeps, sc, energies, quick, out_dir, t_start):
    """Memory fit, ratios, summary, plot, table and the last line, from what ``report`` holds."""
    json_path = out_dir / "benchmark.json"
    lin = report["cycle_length_linearity"]
    # ---- memory linear in variants ----
    xs = [s["n"] for s in sweeps]
    xla_tot = [sum(v for k, v in s["xla_memory"].items()
                   if k in ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes")) for s in sweeps]
    # XLA's buffers, fitted within one linear-solve path (N < 128 run the smaller LAPACK program,
    # N >= 128 the batch-vectorised one: two programs, two lines); the path with more sizes is the
    # summary's, and needs at least two sizes (else the fit falls back to every size, said so)
    # ... against the variants of one call: a batch above MAX_LANES_PER_DEVICE x
    # devices runs in sequential calls of one compiled program (solver.chunk_batch), whose
    # buffers are those of one call
    per_call = [s.get("variants_per_thread", s["n"]) for s in sweeps]
    paths: dict = {}
    for x, y, sw in zip(per_call, xla_tot, sweeps, strict=True):
        paths.setdefault(sw["solver"].get("linear_solver", "?"), []).append((x, y))
    fits = {}
    for path, pts in paths.items():
        if len(pts) >= 2:
            a_, b_ = linfit([p[0] for p in pts], [p[1] for p in pts])
            fits[path] = {"n": [p[0] for p in pts], "intercept_bytes": a_, "bytes_per_variant": b_,
                          "max_rel_residual": max(abs(y - (a_ + b_ * x)) / y for x, y in pts)}
    main_path = max(fits, key=lambda k: (len(fits[k]["n"]), max(fits[k]["n"]))) if fits else None
    if main_path is not None:
        a_x, b_x = fits[main_path]["intercept_bytes"], fits[main_path]["bytes_per_variant"]
        fit_pts = [
            (x, y)
            for x, y, sw in zip(per_call, xla_tot, sweeps, strict=True)
            if sw["solver"].get("linear_solver", "?") == main_path
        ]
    else:
        a_x, b_x = linfit(per_call, xla_tot)
        fit_pts = list(zip(per_call, xla_tot, strict=True))
    a_i, b_i = linfit(xs, [s["run_rss_increment_MB"] for s in sweeps])
    a_p, b_p = linfit(xs, [s["peak_rss_process_MB"] for s in sweeps])
    report["memory_linearity"] = {
        "xla_buffers_bytes": dict(zip(map(str, xs), xla_tot, strict=True)),
        "variants_per_call": dict(zip(map(str, xs), per_call, strict=True)),
        "xla_buffers_fit": {"intercept_bytes": a_x, "bytes_per_variant": b_x, "n": [x for x, _ in fit_pts],
                            "linear_solver": main_path or "every size (no path has two sizes)",
                            "max_rel_residual": max(abs(y - (a_x + b_x * x)) / y for x, y in fit_pts)},
        "xla_buffers_fit_by_linear_solver": fits,
        "run_rss_increment_MB": dict(zip(map(str, xs), [s["run_rss_increment_MB"] for s in sweeps], strict=True)),
        "run_rss_increment_fit_MB": {"intercept": a_i, "per_variant": b_i},
        "peak_rss_process_MB": dict(zip(map(str, xs), [s["peak_rss_process_MB"] for s in sweeps], strict=True)),
        "peak_rss_process_fit_MB": {"intercept": a_p, "per_variant": b_p},
        "note": "the process peak is dominated by the JAX runtime and the XLA compiler (a fixed few hundred MB); "
                "the run's own memory (state, integrals and one step's Jacobian/LU per variant) is what grows with N",
    }

    # ---- ratios and energies side by side ----
    ok = {k: m for k, m in sc["methods"].items() if m.get("chosen_rtol") is not None}
    best_name = min(ok, key=lambda k: ok[k]["per_variant_s_mean"]) if ok else None
    best_t = ok[best_name]["per_variant_s_mean"] if ok else float("nan")
    per_n = []
    for s in sweeps:
        pv = s["run_s"] / s["n"]
        row = {"n": s["n"], "compile_s": s["compile_s"], "run_s": s["run_s"], "per_variant_ms": 1e3 * pv,
               "per_variant_incl_compile_ms": 1e3 * (s["run_s"] + s["compile_s"]) / s["n"],
               "peak_rss_process_MB": s["peak_rss_process_MB"], "run_rss_increment_MB": s["run_rss_increment_MB"],
               "xla_buffers_MB": (sum(v for k, v in s["xla_memory"].items() if k in (
                   "argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes")) / 2**20),
               "per_variant_cpu_ms": s["run_cpu_per_variant_ms"],
               "sim_s_per_wall_s": s["sim_s_per_wall_s"], "load": s["load_after"]}
        for k, m in ok.items():
            row[f"scipy_{k}_per_variant_s"] = m["per_variant_s_mean"]
            row[f"scipy_{k}_loop_s_for_N"] = s["n"] * m["per_variant_s_mean"]
            row[f"ratio_vs_{k}"] = m["per_variant_s_mean"] / pv
            row[f"cpu_ratio_vs_{k}"] = 1e3 * m["per_variant_cpu_s_mean"] / s["run_cpu_per_variant_ms"]
            row[f"ratio_vs_{k}_incl_compile"] = s["n"] * m["per_variant_s_mean"] / (s["run_s"] + s["compile_s"])
        per_n.append(row)
    by_n = {s["n"]: s for s in sweeps}
    head_n = 1024 if 1024 in by_n else max(by_n)
    head = next(r for r in per_n if r["n"] == head_n)
    speedup_one = head.get(f"ratio_vs_{best_name}", float("nan")) if best_name else float("nan")
    par = report.get("processes") or {}
    # the headline is what `effcompare size --workers auto` runs: one worker per core that the
    # process's devices leave (sizing.workers): one process where its batch is split over a device
    # per core, one process per core where it runs on one device
    cores = _cores()
    one_proc_devices = by_n[head_n].get("devices", 1)
    auto_workers = max(1, cores // max(1, one_proc_devices))
    if par.get("per_variant_ms") and par["n"] == head_n and best_name:
        par["ratio_vs_best_scipy"] = 1e3 * best_t / par["per_variant_ms"]
        par["cpu_ratio_vs_best_scipy"] = 1e3 * ok[best_name]["per_variant_cpu_s_mean"] / par["per_variant_cpu_ms"]
    if auto_workers > 1 and par.get("ratio_vs_best_scipy") is not None:
        speedup, headline_path = par["ratio_vs_best_scipy"], f"{par['processes']} processes (size --workers auto)"
    elif auto_workers > 1:
        speedup, headline_path = speedup_one, "one process (the processes were not measured)"
    else:
        speedup, headline_path = speedup_one, (f"one process, the batch split over {one_proc_devices} devices "
                                               "(size --workers auto)")
    compile_max = max(s["compile_s"] for s in sweeps)
    report["summary"] = {
        "per_n": per_n,
        "best_scipy_method": best_name,
        "best_scipy_rtol": ok[best_name]["chosen_rtol"] if ok else None,
        "best_scipy_per_variant_s": best_t,
        "headline_n": head_n,
        "headline_note": (
            "ratio at N = 1024"
            if head_n == 1024
            else f"--quick: ratio at the largest N measured ({head_n}), NOT at 1024"
        ),
        "speedup_vs_scipy": speedup,
        "speedup_path": headline_path,
        "speedup_vs_scipy_one_process": speedup_one,
        "speedup_definition": (
            "best scipy per-variant wall / effcompare per-variant run wall (compile excluded), "
            "effcompare as `effcompare size` runs a sweep on this machine by default "
            "(--workers auto: one process whose batch is split over one CPU device per core; "
            "one worker process per core, `processes`, is measured beside it with "
            "cores / processes devices each). The "
            "scipy loop is the plain one-variant-after-another loop (one process)"
        ),
        "speedup_cpu_time": head.get(f"cpu_ratio_vs_{best_name}") if best_name else None,
        "speedup_cpu_time_note": (
            "the same ratio on CPU seconds (user + system, all threads) instead of wall. "
            "Caveat: the scipy process's CPU includes JAX's runtime threads around every "
            "callback (its CPU exceeds its wall), which inflates this ratio; the wall ratio "
            "is the headline"
        ),
        "speedup_incl_compile": head.get(f"ratio_vs_{best_name}_incl_compile") if best_name else None,
        "speedup_vs_scipy_paired_one_process": (report.get("paired") or {}).get("ratio_median"),
        "speedup_vs_scipy_paired_range": (
            [report["paired"]["ratio_min"], report["paired"]["ratio_max"]]
            if "ratio_min" in (report.get("paired") or {})
            else None
        ),
        "speedup_paired_note": (
            "one process at N = 1024 (the grid of the headline), the sweep and the best scipy "
            "method on the same sampled variants measured in turns (`paired`): the median of the "
            "pairs' ratios, and their range"
        ),
        "energies_side_by_side": energies,
        "energy_tolerance_rel": ENERGY_TOL,
        "targets_vs_measured": {
            "per_variant_speedup_at_1024 >= 300": {
                "measured": speedup,
                "met": bool(speedup >= 300) if head_n == 1024 else None,
            },
            "jit_compile_s < 30": {"measured_max": compile_max, "met": compile_max < 30},
            "memory_linear_in_variants": {
                "xla_bytes_per_variant": b_x,
                "max_rel_residual": report["memory_linearity"]["xla_buffers_fit"]["max_rel_residual"],
            },
            "cost_linear_in_cycle_length": {
                "run_ratio_full_over_half": lin["run_ratio_full_over_half"],
                "steps_ratio": lin["steps_ratio"],
                "attempts_ratio": lin["attempts_ratio"],
            },
        },
    }
    eff_to = "after_processes" if par.get("per_variant_ms") else "after_sweeps"  # the headline's phase ends
    report["summary"]["machine_speed_noise"] = speed_noise(report.get("machine_speed"), speedup,
                                                          "after_sweeps", eff_to, "after_scipy")
    report["load_at_end"] = load()
    report["code_at_end"] = code_state()
    hashes = {report["code_at_start"]["model_files_sha256"], report["code_at_end"]["model_files_sha256"]}
    hashes |= {s["code"]["model_files_sha256"] for s in sweeps if "code" in s}
    if "code" in (report.get("paired") or {}):
        hashes.add(report["paired"]["code"]["model_files_sha256"])
    report["summary"]["code_consistent"] = len(hashes) == 1
    if len(hashes) != 1:
        report["summary"]["code_warning"] = ("the model's files changed while this benchmark ran (see code_at_start, "
                                             "code_at_end and each sweep's code): its figures mix code versions")
    report["total_wall_s"] = report.get("total_wall_s_before_additions", 0.0) + time.perf_counter() - t_start
    json_path.write_text(json.dumps(report, indent=2, default=float))
    make_plot(out_dir / "time_per_variant.png", sweeps, ok, quick, report.get("processes"))

    # ---- table ----
    print()
    print(f"{'N':>5} {'compile s':>9} {'run s':>8} {'ms/var':>8} {'peakRSS MB':>10} {'run +MB':>8} {'XLA MB':>7} "
          f"{'sim-s/s':>8} {'x' + (best_name or '-'):>8} {'cpu x':>6}  load")
    for r in per_n:
        print(f"{r['n']:5d} {r['compile_s']:9.2f} {r['run_s']:8.3f} {r['per_variant_ms']:8.2f} "
              f"{r['peak_rss_process_MB']:10.0f} {r['run_rss_increment_MB']:8.1f} {r['xla_buffers_MB']:7.2f} "
              f"{r['sim_s_per_wall_s']:8.1f} {r.get(f'ratio_vs_{best_name}', float('nan')):8.1f} "
              f"{r.get(f'cpu_ratio_vs_{best_name}', float('nan')):6.1f}  {r['load']}")
    for k, m in sc["methods"].items():
        if m.get("chosen_rtol") is None:
            print(f"scipy {k}: no tolerance on the ladder met {100 * ENERGY_TOL:g} %")
        else:
            print(
                f"scipy {k}: rtol {m['chosen_rtol']:g}, {m['per_variant_s_mean']:.2f} s/variant "
                f"({m['per_variant_s_min']:.2f}..{m['per_variant_s_max']:.2f}; "
                f"CPU {m['per_variant_cpu_s_mean']:.2f} s), "
                f"{m['sim_s_per_wall_s']:.2f} sim-s/s"
            )
    for e in energies:
        print(
            "  variant {variant} ({pump_cm3_rev:.1f}, {charge_cm3_rev:.1f}) cm3/rev: effcompare "
            "{effcompare_shaft_J:.2f} J".format(
                **e
            )
            + "".join(
                f", {k} {e[f'{k}_shaft_J']:.2f} J ({100 * e[f'{k}_rel_diff']:+.3f} %)"
                for k in ok
                if f"{k}_shaft_J" in e
            )
        )
    print(
        f"cycle length: full/half run {lin['run_ratio_full_over_half']:.2f} (steps {lin['steps_ratio']:.2f}, attempts "
        f"{lin['attempts_ratio']:.2f}); "
        f"XLA buffers {b_x / 1024:.1f} KiB/variant"
    )
    print(f"wrote {json_path} and {out_dir / 'time_per_variant.png'} in {report['total_wall_s']:.0f} s; "
          f"load {report['load_at_end']}")
    code = report["code_at_end"]
    print(f"code: git {code['git_head']}" + (" + uncommitted model changes" if code["git_dirty"] else "")
          + f", model files {code['model_files_sha256']}"
          + ("" if report["summary"]["code_consistent"] else "  WARNING: the model changed during the run"))
    if par.get("ratio_vs_best_scipy") is not None:
        print(
            f"one process: {speedup_one:.1f}x; {par['processes']} processes: {par['ratio_vs_best_scipy']:.1f}x "
            f"({par['per_variant_ms']:.2f} ms/variant, CPU ratio "
            f"{par.get('cpu_ratio_vs_best_scipy', float('nan')):.1f}x); "
            f"headline: {headline_path}"
        )
    pr = report.get("paired") or {}
    if "ratio_median" in pr:
        print(f"paired (one process, N = {pr['n']}, {len(pr['pairs'])} pairs in turns with scipy "
              f"{pr['scipy_method']}): median {pr['ratio_median']:.1f}x, range {pr['ratio_min']:.1f}.."
              f"{pr['ratio_max']:.1f}x")
    noise = report["summary"]["machine_speed_noise"]
    if "rerun_band" in noise:
        print(f"machine speed over the run: python x{noise['python_spread']:.2f}, scipy x{noise['scipy_spread']:.2f}, "
              f"XLA x{noise['xla_spread']:.2f} (slowest / fastest probe); at the median speed "
              f"{noise['speedup_vs_scipy_at_median_speed']:.1f}x, rerun band {noise['rerun_band'][0]:.1f}.."
              f"{noise['rerun_band'][1]:.1f}x")
    print(f"speedup_vs_scipy={speedup:.1f}")
    return 0




if __name__ == "__main__":
    sys.exit(main())
