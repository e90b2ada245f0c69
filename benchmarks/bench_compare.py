#!/usr/bin/env python
"""Benchmark: the default ``effcompare compare`` end to end, cold and with JAX's persistent cache.

Runs ``python -m effcompare compare -o TMP`` (every registered architecture on the default
cycles, time series recorded, figures and report built) in a fresh process:

1. ``cold``: an empty effcompare cache folder (``EFFCOMPARE_CACHE_DIR`` = a new folder,
   ``JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=0``): every case traces and compiles, and the
   compiled executables and exported programs are written on the way (writing costs little);
2. ``warm``: the same command again with that folder: compiles and traces become reads.

``--plain-cold`` adds a run in another new, empty folder with JAX's own cache thresholds (the
out-of-the-box first run).
Each line effcompare writes to stderr is time-stamped on arrival, so the JSON also has the
time from start to each case's start. Target: cold < 60 s on 2 cores (measured, not asserted).

Writes ``compare.json`` under ``--out`` (default benchmarks/results/); last stdout line
``compare_cold_s=<s> compare_warm_s=<s>``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_sweep import code_state, machine_info  # noqa: E402

TARGET_COLD_S = 60.0
_CACHE_ENV = ("JAX_COMPILATION_CACHE_DIR", "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
              "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES")


def load():
    return [round(x, 2) for x in os.getloadavg()]


def _rows(path: str) -> int:
    """Data rows of a CSV file with a header (0 when it is missing)."""
    if not os.path.isfile(path):
        return 0
    with open(path, encoding="utf-8") as fh:
        return sum(1 for _ in fh) - 1


def one_run(label: str, cache_dir: str | None, timeout: float) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in _CACHE_ENV}
    env.pop("XLA_FLAGS", None)
    for k in ("EFFCOMPARE_CACHE", "EFFCOMPARE_PROGRAM_CACHE"):
        env.pop(k, None)
    # effcompare's own cache folder, never the user's: the compiled executables (jax/) and the
    # exported programs (programs/) as a user's command keeps them (workers.enable_compilation_cache)
    env["EFFCOMPARE_CACHE_DIR"] = cache_dir if cache_dir is not None else tempfile.mkdtemp(prefix="effcompare_plain_")
    if cache_dir is not None:
        env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
        env["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
    out = tempfile.mkdtemp(prefix=f"effcompare_bench_{label}_")
    cmd = [sys.executable, "-m", "effcompare", "compare", "-o", out]
    ld0 = load()
    t0 = time.perf_counter()
    # stdout (the output folder's name, known already) is not read; stderr's lines are timestamped
    # by a thread (communicate() would read stderr too, racing that thread for the case lines)
    p = subprocess.Popen(cmd, cwd=str(REPO), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines = []

    def pump_stderr():
        for line in p.stderr:
            lines.append((time.perf_counter() - t0, line.rstrip()))

    th = threading.Thread(target=pump_stderr, daemon=True)
    th.start()
    try:
        p.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()
    th.join(5)
    wall = time.perf_counter() - t0
    cases = [{"t_s": round(t, 2), "line": ln[len("effcompare: "):]} for t, ln in lines if ln.startswith("effcompare: ")]
    res = {
        "label": label,
        "command": " ".join(["python", "-m", "effcompare", "compare", "-o", "TMP"]),
        "persistent_cache": cache_dir is not None,
        "returncode": p.returncode,
        "wall_s": wall,
        "case_starts": cases,
        "stderr_tail": [ln for _, ln in lines[-12:]],
        "load_before": ld0,
        "load_after": load(),
        "output_files": sorted(os.listdir(out)) if os.path.isdir(out) else [],
        "summary_rows": _rows(os.path.join(out, "summary.csv")),
    }
    if cache_dir is not None and os.path.isdir(cache_dir):
        files = [os.path.join(dp, f) for dp, _, fs in os.walk(cache_dir) for f in fs]
        res["cache_entries"] = len(files)
        res["cache_MB"] = sum(os.path.getsize(f) for f in files) / 2**20
    shutil.rmtree(out, ignore_errors=True)
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(REPO / "benchmarks" / "results"), help="output folder")
    ap.add_argument("--plain-cold", action="store_true", help="also a run with no persistent-cache variables")
    ap.add_argument("--timeout", type=float, default=600.0, help="per run [s]")
    args = ap.parse_args(argv)
    out_dir = Path(args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    cache = tempfile.mkdtemp(prefix="effcompare_jaxcache_")
    report = {
        "benchmark": "effcompare compare end to end",
        "machine": machine_info(),
        "target_cold_s": TARGET_COLD_S,
        "load_at_start": load(),
        "code_at_start": code_state(exclude=()),
        "runs": [],
    }
    try:
        plan = ([("plain_cold", None)] if args.plain_cold else []) + [("cold", cache), ("warm", cache)]
        for label, cdir in plan:
            print(f"{label}: python -m effcompare compare -o TMP  load {load()}", flush=True)
            r = one_run(label, cdir, args.timeout)
            report["runs"].append(r)
            print(f"  {r['wall_s']:.1f} s, rc {r['returncode']}, {len(r['case_starts'])} cases"
                  + (f", cache {r.get('cache_entries', 0)} entries {r.get('cache_MB', 0):.1f} MB" if cdir else "")
                  + f"  load {r['load_after']}", flush=True)
            for c in r["case_starts"]:
                print(f"    +{c['t_s']:6.1f} s  {c['line']}")
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    by = {r["label"]: r for r in report["runs"]}
    report["cold_s"] = by["cold"]["wall_s"]
    report["warm_s"] = by["warm"]["wall_s"]
    report["cache_saving_s"] = by["cold"]["wall_s"] - by["warm"]["wall_s"]
    report["cold_target_met"] = by["cold"]["wall_s"] < TARGET_COLD_S
    report["note"] = ("cold = empty persistent cache (it is filled on the way); warm = the same command with that "
                      "cache. Times include Python/JAX start-up, every case's simulation and the report build. "
                      "The architectures run are whatever the registry holds in this working tree.")
    report["load_at_end"] = load()
    report["code_at_end"] = code_state(exclude=())
    report["code_consistent"] = (report["code_at_start"]["model_files_sha256"]
                                 == report["code_at_end"]["model_files_sha256"])
    (out_dir / "compare.json").write_text(json.dumps(report, indent=2))
    code = report["code_at_end"]
    print(f"wrote {out_dir / 'compare.json'}; code: git {code['git_head']}"
          + (" + uncommitted model changes" if code["git_dirty"] else "")
          + ("" if report["code_consistent"] else "  WARNING: the model changed during the run"))
    print(f"compare_cold_s={report['cold_s']:.1f} compare_warm_s={report['warm_s']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
