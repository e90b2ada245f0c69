#!/usr/bin/env python
"""Benchmark: the commands users wait for, timed as they run them, cold and warm.

Each command runs as its own ``python -m effcompare ...`` process:

* ``cold``: effcompare's cache folder empty (``EFFCOMPARE_CACHE_DIR`` = a new folder, so no
  compiled executable in JAX's compilation cache and no exported program in the program store);
* ``warm``: the same command again, with the folder the cold run filled.

Commands (the targets of the issue that asked for this, on 2 cores):

* ``simulate -a dc_pump -c lane_change_20kmh``: cold <= 12 s, warm <= 3 s
* ``compare`` (the default matrix): cold <= 20 s, warm <= 6 s
* ``size -a dc_pump -c static_loading`` on a 32 x 32 grid (1,024 variants): cold <= 15 s, warm <= 6 s

and the start-up: ``python -c "import effcompare"``, ``effcompare --help`` and ``effcompare list``
(under 2 s). ``--repeat K`` runs each cold/warm pair K times (a fresh cache folder each time)
and keeps every time; the figures are the minimum (the machine is shared: the minimum is the
least disturbed run). Each run records the manifest's ``programs`` entry (exported, loaded,
traced: effcompare/programs.py), the load average around it and the exit status.

The results go into ``benchmark.json`` under ``--out`` (default benchmarks/results/) as its
``commands`` entry, beside the sweep benchmark's figures (bench_sweep.py writes the rest of that
file), with the kernel's per-variant time and its paired ratio against the scipy loop copied from
them where they are there. The last line printed is ``size_1024_warm_s=...``.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sweep import machine_info  # noqa: E402

SIZE_GRID = ["--grid", "pump.displacement=14:26:32", "--grid", "charge_pump.displacement=4:10:32"]
COMMANDS = {
    "simulate": (["simulate", "-a", "dc_pump", "-c", "lane_change_20kmh"], 12.0, 3.0),
    "compare": (["compare"], 20.0, 6.0),
    "size_1024": (["size", "-a", "dc_pump", "-c", "static_loading", *SIZE_GRID], 15.0, 6.0),
}
STARTUP = {
    "import": [sys.executable, "-c", "import effcompare"],
    "help": [sys.executable, "-m", "effcompare", "--help"],
    "list": [sys.executable, "-m", "effcompare", "list"],
}
STARTUP_TARGET_S = 2.0
_STRIP = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
          "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "EFFCOMPARE_CACHE", "EFFCOMPARE_PROGRAM_CACHE",
          "XLA_FLAGS", "EFFCOMPARE_THREADS", "EFFCOMPARE_DEVICES")


def versions() -> dict:
    """The installed versions of the packages a command's start-up time depends on (ml_dtypes
    0.7.0 with numpy 2.4 costs about 1 CPU-second in every process that imports jax: pyproject.toml
    asks for < 0.7), read from their metadata without importing them."""
    from importlib import metadata

    out = {}
    for name in ("jax", "jaxlib", "ml_dtypes", "numpy", "scipy", "pandas", "matplotlib", "pint"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _env(cache_dir: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in _STRIP}
    env["EFFCOMPARE_CACHE_DIR"] = cache_dir
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def timed(cmd: list[str], env: dict, timeout: float) -> dict:
    """One run: its wall time and, beside it, the CPU seconds of the process and its children
    (user + system): on a loaded machine the wall time grows with the other processes' share of
    the cores, the CPU time much less."""
    ld0 = load()
    c0 = _children_cpu()
    t0 = time.perf_counter()
    try:
        p = subprocess.run(cmd, cwd=str(REPO), env=env, capture_output=True, text=True, timeout=timeout)
        rc, err = p.returncode, p.stderr
    except subprocess.TimeoutExpired:
        rc, err = 124, "timed out"
    return {"wall_s": time.perf_counter() - t0, "cpu_s": _children_cpu() - c0, "returncode": rc,
            "load_before": ld0, "load_after": load(), "stderr_tail": err.strip().splitlines()[-3:]}


def run_command(name: str, repeat: int, timeout: float) -> dict:
    args, cold_target, warm_target = COMMANDS[name]
    runs = []
    for _ in range(repeat):
        cache = tempfile.mkdtemp(prefix="effcompare_bench_cache_")
        try:
            pair = {}
            for label in ("cold", "warm"):
                out = tempfile.mkdtemp(prefix=f"effcompare_bench_{name}_{label}_")
                cmd = [sys.executable, "-m", "effcompare", *args, "-o", out, "--overwrite"]
                r = timed(cmd, _env(cache), timeout)
                man = Path(out) / "manifest.json"
                if man.is_file():
                    progs = json.loads(man.read_text()).get("programs", {})
                    r["programs"] = {k: progs.get(k) for k in ("exported", "loaded", "traced")}
                shutil.rmtree(out, ignore_errors=True)
                pair[label] = r
                print(f"  {name} {label}: {r['wall_s']:.1f} s (cpu {r['cpu_s']:.1f} s) rc {r['returncode']} "
                      f"programs {r.get('programs')} load {r['load_after']}", flush=True)
            runs.append(pair)
        finally:
            shutil.rmtree(cache, ignore_errors=True)
    ok = [p for p in runs if p["cold"]["returncode"] == 0 and p["warm"]["returncode"] == 0]
    cold = min((p["cold"]["wall_s"] for p in ok), default=float("nan"))
    warm = min((p["warm"]["wall_s"] for p in ok), default=float("nan"))
    cold_cpu = min((p["cold"]["cpu_s"] for p in ok), default=float("nan"))
    warm_cpu = min((p["warm"]["cpu_s"] for p in ok), default=float("nan"))
    return {
        "name": name,
        "command": " ".join(["python", "-m", "effcompare", *args, "-o", "TMP"]),
        "cold_s": cold,
        "warm_s": warm,
        "cold_cpu_s": cold_cpu,
        "warm_cpu_s": warm_cpu,
        "cold_target_s": cold_target,
        "warm_target_s": warm_target,
        "cold_target_met": cold <= cold_target,
        "warm_target_met": warm <= warm_target,
        "runs": runs,
    }


def run_startup(repeat: int) -> list[dict]:
    out = []
    for name, cmd in STARTUP.items():
        env = _env(tempfile.gettempdir())
        times = [timed(cmd, env, 120.0) for _ in range(repeat)]
        best = min(t["wall_s"] for t in times)
        out.append({"name": name, "command": " ".join(["python", *cmd[1:]]), "wall_s": best,
                    "cpu_s": min(t["cpu_s"] for t in times),
                    "target_s": STARTUP_TARGET_S, "target_met": best < STARTUP_TARGET_S, "runs": times})
        print(f"  {name}: {best:.2f} s (cpu {min(t['cpu_s'] for t in times):.2f} s)", flush=True)
    return out


def kernel_figures(bench: dict) -> dict:
    """The sweep kernel's figures at N = 1024 from bench_sweep.py's part of benchmark.json."""
    s = bench.get("summary", {})
    per_n = {str(r.get("n")): r for r in s.get("per_n", []) if isinstance(r, dict)}
    row = per_n.get("1024", {})
    return {
        "per_variant_ms_at_1024": row.get("per_variant_ms"),
        "speedup_vs_scipy_paired": s.get("speedup_vs_scipy_paired_one_process"),
        "speedup_vs_scipy_paired_range": s.get("speedup_vs_scipy_paired_range"),
        "measured_with": bench.get("command"),
        "note": "from bench_sweep.py's run recorded in this file (its 'summary'), not measured by bench_commands.py",
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results"), help="folder of benchmark.json")
    ap.add_argument("--repeat", type=int, default=2, help="cold/warm pairs per command (the minimum is kept)")
    ap.add_argument("--only", action="append", choices=sorted(COMMANDS), help="only these commands")
    ap.add_argument("--timeout", type=float, default=600.0, help="per run [s]")
    args = ap.parse_args(argv)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / "benchmark.json"
    bench = json.loads(path.read_text()) if path.is_file() else {}
    started = time.perf_counter()
    print(f"versions: {versions()}", flush=True)
    print(f"start-up (best of {args.repeat}):", flush=True)
    startup = run_startup(args.repeat)
    results = []
    for name in args.only or list(COMMANDS):
        print(f"{name} ({args.repeat} cold/warm pairs):", flush=True)
        results.append(run_command(name, args.repeat, args.timeout))
    bench["commands"] = {
        "benchmark": "effcompare commands end to end (benchmarks/bench_commands.py)",
        "date": dt.date.today().isoformat(),
        "machine": machine_info(),
        "versions": versions(),
        "method": "each run a new process; cold = an empty EFFCOMPARE_CACHE_DIR (no compiled executable, no exported "
                  "program), warm = the same command again with the folder the cold run filled; figures are the "
                  "minimum over the repeats on a shared machine",
        "startup": startup,
        "commands": results,
        "kernel": kernel_figures(bench),
        "wall_s": time.perf_counter() - started,
    }
    path.write_text(json.dumps(bench, indent=2))
    print(f"wrote {path}")
    for r in results:
        print(f"{r['name']}_cold_s={r['cold_s']:.1f} {r['name']}_warm_s={r['warm_s']:.1f}")
    by = {r["name"]: r for r in results}
    if "size_1024" in by:
        print(f"size_1024_warm_s={by['size_1024']['warm_s']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
