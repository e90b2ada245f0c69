"""A synthetic whole-shift measured log: the built-in working cycles back to back, sampled at a
logger's rate, as a CAN export with its mapping file (effcompare/logs.py).

    python scripts/make_shift_log.py OUT_DIR [--hours 8] [--rate 100]

writes ``OUT_DIR/shift.csv`` (columns ``t_ms``, ``ART_ANGLE_RAW`` in 0.01 deg counts offset by
40 deg, ``VehSpd`` km/h, ``EngSpd`` rpm, ``BaseTq`` N m, a little sensor noise) and
``OUT_DIR/shift.toml`` (the mapping; ``effcompare simulate -a dc_pump -c OUT_DIR/shift.toml``).
The shift repeats short_loading, load_and_carry and static_loading in turn, with a 20 s idle at
standstill between two cycles; it exercises the bounds of long runs (effcompare/bounds.py), not
the physics: it is not a measured log.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from effcompare.cycles import builtin_cycles, load_cycle

PATTERN = ("short_loading", "load_and_carry", "static_loading")
IDLE_S = 20.0
# [rpm/s] the engine speed's largest rate in the log: a logged speed is the engine's own, which
# follows its governor through its inertia (an unloaded diesel of this class runs up from low idle
# to rated in about a second), never a step from one sample to the next
RPM_RATE = 1500.0


def rate_limited(x: np.ndarray, rate: float, dt: float) -> np.ndarray:
    """``x`` followed at most ``rate`` per second (samples ``dt`` apart)."""
    out = np.empty_like(x)
    step, y = rate * dt, float(x[0])
    for i, v in enumerate(x.tolist()):
        y += min(max(v - y, -step), step)
        out[i] = y
    return out


def shift(hours: float, rate: float, seed: int = 0):
    """(t [s], articulation [deg], speed [km/h], engine [rpm], base torque [N m]) at ``rate`` Hz."""
    rng = np.random.default_rng(seed)
    have = builtin_cycles()
    cycles = [load_cycle(have[n]) for n in PATTERN if n in have]
    total = hours * 3600.0
    dt = 1.0 / rate
    parts, t0, k = [], 0.0, 0
    while t0 < total:
        c = cycles[k % len(cycles)]
        k += 1
        tc = np.arange(0.0, c.duration, dt)
        tt = c.time - c.time[0]
        cols = [np.degrees(np.interp(tc, tt, c.articulation_cmd)), np.interp(tc, tt, c.speed) * 3.6,
                np.interp(tc, tt, c.engine_speed) * 30 / math.pi, np.interp(tc, tt, c.base_torque)]
        ti = np.arange(0.0, IDLE_S, dt)  # idle: standstill, the last articulation held, low idle
        idle = [np.full(ti.size, cols[0][-1]), np.zeros(ti.size), np.full(ti.size, 900.0), np.full(ti.size, 20.0)]
        parts.append((t0 + tc, *cols))
        parts.append((t0 + c.duration + ti, *idle))
        t0 += c.duration + IDLE_S
    t, art, speed, rpm, torque = (np.concatenate(x) for x in zip(*parts, strict=True))
    keep = t <= total
    t, art, speed, rpm, torque = t[keep], art[keep], speed[keep], rpm[keep], torque[keep]
    # the idle <-> working speed changes as an operator and an engine make them: up to the next
    # cycle's speed before it starts (the rate limit run backwards), down after it has ended
    rpm = np.maximum(rate_limited(rpm, RPM_RATE, dt), rate_limited(rpm[::-1], RPM_RATE, dt)[::-1])
    art = art + rng.normal(0.0, 0.02, t.size)  # sensor noise
    rpm = rpm + rng.normal(0.0, 2.0, t.size)
    return t, art, speed, rpm, torque


def write(out: Path, hours: float, rate: float) -> tuple[Path, Path]:
    out.mkdir(parents=True, exist_ok=True)
    t, art, speed, rpm, torque = shift(hours, rate)
    log = out / "shift.csv"
    raw = np.round((art + 40.0) / 0.01).astype(np.int64)
    data = np.column_stack([np.round(t * 1e3).astype(np.int64), raw, np.round(speed, 2), np.round(rpm, 1),
                            np.round(torque, 1)])
    np.savetxt(log, data, fmt=["%d", "%d", "%.2f", "%.1f", "%.1f"], delimiter=",",
               header="t_ms,ART_ANGLE_RAW,VehSpd,EngSpd,BaseTq", comments="")
    mapping = out / "shift.toml"
    mapping.write_text(
        f'log = "shift.csv"\nname = "shift_{hours:g}h"\n'
        f'source = "synthetic shift log: {", ".join(PATTERN)} back to back with {IDLE_S:g} s idles, {rate:g} Hz, '
        'scripts/make_shift_log.py (not measured)"\n'
        'mechanics = "switching"\n'
        f'resample_interval = "{1e3 / rate:g} ms"\n'
        "[columns.time_s]\ncolumn = \"t_ms\"\nunit = \"ms\"\n"
        "[columns.articulation_cmd_deg]\ncolumn = \"ART_ANGLE_RAW\"\nunit = \"deg\"\nscale = 0.01\noffset = -40.0\n"
        "[columns.speed_kmh]\ncolumn = \"VehSpd\"\nunit = \"km/h\"\n"
        "[columns.engine_speed_rpm]\ncolumn = \"EngSpd\"\nunit = \"rpm\"\n"
        "[columns.engine_base_torque_Nm]\ncolumn = \"BaseTq\"\nunit = \"N*m\"\n",
        encoding="utf-8",
    )
    return log, mapping


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path)
    ap.add_argument("--hours", type=float, default=8.0)
    ap.add_argument("--rate", type=float, default=100.0, help="samples per second")
    a = ap.parse_args()
    log, mapping = write(a.out, a.hours, a.rate)
    print(mapping)


if __name__ == "__main__":
    main()
