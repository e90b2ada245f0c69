"""A whole-shift log end to end: the import, and `effcompare simulate` on it or on its first part.

    python benchmarks/bench_shift_log.py [--hours 8] [--rate 100] [--simulate-s S] [--filter-hz F] [--out DIR]

writes the synthetic shift log (scripts/make_shift_log.py) into DIR (default a temporary folder),
then measures, each in its own process under ``/usr/bin/time -v``:

- ``import``: ``load_log`` of the whole log (wall, CPU, peak RSS, rows);
- ``simulate``: ``effcompare simulate -a dc_pump`` on the log's first ``--simulate-s`` seconds
  (``end`` in a copy of the mapping; 0: no simulation, ``all``: the whole log), with its CPU
  seconds per simulated second, peak RSS, and the summary's status and balance residual. The part
  is recorded at the interval the whole log gets (effcompare/bounds.py: ``recording_options``;
  0.2 s for 8 hours): recorded steps land on every sample, so the interval sets the step count
  as much as the cycle does, and the part's rate is the whole run's.

``--filter-hz F`` sets ``filter_hz = F`` in the mapping (effcompare/logs.py: the command and
the speeds low-passed at F Hz) for both. Prints one JSON object. It asserts nothing: the figures
depend on the machine and its load (on a shared machine the CPU seconds are the steadier figure).
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "scripts")]  # this checkout's package and the log generator


def timed(cmd: list[str], cwd: Path) -> dict:
    """Run ``cmd`` under /usr/bin/time -v: exit status, wall, user + system CPU, peak RSS, stdout."""
    p = subprocess.run(["/usr/bin/time", "-v", *cmd], cwd=cwd, capture_output=True, text=True)
    err = p.stderr

    def field(name: str) -> str:
        m = re.search(rf"{re.escape(name)}: (.+)", err)
        return m.group(1).strip() if m else ""

    wall = field("Elapsed (wall clock) time (h:mm:ss or m:ss)")
    secs = 0.0
    for part in wall.split(":"):
        secs = secs * 60 + float(part or 0)
    return {"rc": p.returncode, "wall_s": round(secs, 2),
            "cpu_s": round(float(field("User time (seconds)") or 0) + float(field("System time (seconds)") or 0), 2),
            "peak_rss_MB": round(int(field("Maximum resident set size (kbytes)") or 0) / 1024, 1),
            "stdout": p.stdout.strip(), "stderr_tail": err.split("\tCommand being timed")[0].strip()[-400:]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hours", type=float, default=8.0)
    ap.add_argument("--rate", type=float, default=100.0)
    ap.add_argument("--simulate-s", default="600", help="seconds of the log to simulate (0: none; all: the whole)")
    ap.add_argument("--filter-hz", type=float, default=None, help="filter_hz in the mapping (default: none)")
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    out = a.out or Path(tempfile.mkdtemp(prefix="effcompare-shift-"))
    import make_shift_log

    log, mapping = make_shift_log.write(out, a.hours, a.rate)
    if a.filter_hz is not None:
        mapping.write_text(mapping.read_text(encoding="utf-8").replace(
            "\n[columns.time_s]", f"\nfilter_hz = {a.filter_hz!r}\n[columns.time_s]", 1), encoding="utf-8")
    py = sys.executable
    record: dict = {"hours": a.hours, "rate_hz": a.rate, "log_MB": round(log.stat().st_size / 2**20, 1),
                    "filter_hz": a.filter_hz}
    probe = ("import time; t = time.perf_counter(); from effcompare.logs import load_log; "
             f"c = load_log({str(mapping)!r}); print(c.time.size, c.duration, round(time.perf_counter() - t, 2))")
    imp = timed([py, "-c", probe], ROOT)
    rows, duration, load_s = (imp["stdout"].split() + ["", "", ""])[:3]
    record["import"] = {**{k: imp[k] for k in ("rc", "wall_s", "cpu_s", "peak_rss_MB")},
                        "rows": int(rows or 0), "duration_s": float(duration or 0), "load_log_s": float(load_s or 0)}
    if a.simulate_s != "0":
        part = mapping
        if a.simulate_s != "all":
            part = out / "shift_part.toml"
            text = mapping.read_text(encoding="utf-8").replace("\n[columns.time_s]", f'\nend = "{a.simulate_s} s"\n'
                                                               "[columns.time_s]", 1)
            part.write_text(text, encoding="utf-8")
        from effcompare.bounds import recording_options
        from effcompare.solver import SolverOptions

        interval = recording_options(SolverOptions(), a.hours * 3600.0).output_interval
        run_dir = out / "run"
        sim = timed([py, "-m", "effcompare", "simulate", "-a", "dc_pump", "-c", str(part), "--output-interval",
                     f"{interval:g}", "--max-cpu-hours", "inf", "-o", str(run_dir)], ROOT)
        rec = {k: sim[k] for k in ("rc", "wall_s", "cpu_s", "peak_rss_MB")}
        summary = run_dir / "summary.csv"
        if summary.exists():
            with open(summary, newline="") as f:
                row = next(csv.DictReader(f))
            simulated = float(row["duration_s"])
            rec.update(simulated_s=simulated, status=row["status"], reason=row["reason"],
                       cpu_s_per_simulated_s=round(sim["cpu_s"] / simulated, 4),
                       balance_residual_of_shaft=float(row["balance_residual_J"]) / float(row["shaft_energy_J"]))
            manifest = json.loads((run_dir / "manifest.json").read_text())
            rec["output_interval_s"] = manifest.get("solver", {}).get("output_interval_s")
        else:
            rec["stderr_tail"] = sim["stderr_tail"]
        record["simulate"] = rec
    print(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
