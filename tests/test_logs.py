"""Measured logs through a mapping file: resampling, error messages, same results as native."""

from __future__ import annotations

import numpy as np
import pytest

from effcompare.cycles import load_cycle, resolve_cycle
from effcompare.errors import InputError
from effcompare.logs import load_log

MAPPING = """\
log = "run.csv"
name = "logged"
source = "test: the native cycle written as a CAN export"
resample_interval = "10 ms"
max_gap = "50 ms"

[columns.time_s]
column = "t_ms"
unit = "ms"
[columns.articulation_cmd_deg]
column = "ART_RAW"
unit = "deg"
scale = 0.01
offset = -40.0
[columns.speed_kmh]
column = "VehSpd"
unit = "km/h"
[columns.engine_speed_rpm]
column = "EngSpd"
unit = "rpm"
[columns.engine_base_torque_Nm]
column = "EngTrq"
unit = "N*m"
"""


def native_cycle(path, duration=3.0, dt=0.01):
    """A short travelling cycle on a 10 ms grid, angles on 0.01 deg steps (the sensor's count)."""
    t = np.round(np.arange(0.0, duration + dt / 2, dt), 9)
    ang = np.round(6.0 * np.sin(np.pi * t / duration) ** 2, 2)
    speed = np.round(4.0 + 1.0 * t / duration, 3)
    rpm = np.round(1500.0 + 200.0 * t / duration, 1)
    torque = np.round(60.0 + 10.0 * t, 2)
    lines = [
        "# name: native",
        "# source: test",
        "time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm,engine_base_torque_Nm",
    ]
    lines += [
        f"{a:.2f},{b:.2f},{c:.3f},{d:.1f},{e:.2f}" for a, b, c, d, e in zip(t, ang, speed, rpm, torque, strict=True)
    ]
    path.write_text("\n".join(lines) + "\n")
    return t, ang, speed, rpm, torque


def as_log(path, t, ang, speed, rpm, torque, t0_ms=123456):
    """The same signals as a CAN export: ms timestamps, raw counts, signals in other orders."""
    lines = ["EngSpd,t_ms,VehSpd,ART_RAW,EngTrq,Other"]
    for a, b, c, d, e in zip(t, ang, speed, rpm, torque, strict=True):
        counts = int(round((b + 40.0) / 0.01))
        lines.append(f"{d:.1f},{t0_ms + round(a * 1000)},{c:.3f},{counts},{e:.2f},x")
    path.write_text("\n".join(lines) + "\n")


@pytest.fixture
def pair(tmp_path):
    native = tmp_path / "native.csv"
    sig = native_cycle(native)
    as_log(tmp_path / "run.csv", *sig)
    mapping = tmp_path / "map.toml"
    mapping.write_text(MAPPING)
    return native, tmp_path / "run.csv", mapping


def test_log_equals_native(pair):
    native, log, mapping = pair
    a = load_cycle(native)
    for b in (resolve_cycle(str(mapping)), resolve_cycle(f"{log}::{mapping}")):
        assert b.name == "logged" and b.mechanics == a.mechanics == "three_dof"
        assert b.time.shape == a.time.shape
        for k in ("time", "articulation_cmd", "speed", "engine_speed", "base_torque"):
            np.testing.assert_allclose(getattr(b, k), getattr(a, k), rtol=1e-11, atol=1e-11, err_msg=k)
        assert np.all(np.isnan(b.tire_friction))
        assert "sha256" in b.describe()["imported_from"] and b.path == log.resolve()


def test_resampling_of_irregular_multirate_log(tmp_path):
    """Jittered timestamps, a slow signal with empty cells: linear signals come back exactly."""
    rng = np.random.default_rng(0)
    t = np.cumsum(rng.uniform(0.004, 0.016, 400))  # s, irregular
    lines = ["time,angle,speed,rpm"]
    for k, ti in enumerate(t):
        slow = f"{1500 + 100 * ti:.6f}" if k % 5 == 0 else ""  # engine speed at a fifth of the rate
        lines.append(f"{ti:.6f},{2.0 * ti:.6f},{3.0 + ti:.6f},{slow}")
    (tmp_path / "log.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "m.toml").write_text(
        'log = "log.csv"\nsource = "test"\nmax_gap = "0.2 s"\n'
        '[columns.time_s]\ncolumn = "time"\nunit = "s"\n'
        '[columns.articulation_cmd_deg]\ncolumn = "angle"\nunit = "deg"\n'
        '[columns.speed_kmh]\ncolumn = "speed"\nunit = "km/h"\n'
        '[columns.engine_speed_rpm]\ncolumn = "rpm"\nunit = "rpm"\n'
        '[columns.engine_base_torque_Nm]\nconstant = 40\nunit = "N*m"\n'
    )
    c = load_log(tmp_path / "m.toml")
    assert c.name == "log"  # default: the log's file name
    dt = np.diff(c.time)
    np.testing.assert_allclose(dt, 0.01, atol=1e-9)
    # the grid starts at the latest first sample (the slow signal's first is row 0)
    t_abs = t[0] + c.time
    np.testing.assert_allclose(np.degrees(c.articulation_cmd), 2.0 * t_abs, atol=1e-5)
    np.testing.assert_allclose(c.speed * 3.6, 3.0 + t_abs, atol=1e-5)
    np.testing.assert_allclose(c.engine_speed * 30 / np.pi, 1500 + 100 * t_abs, atol=1e-4)
    np.testing.assert_allclose(c.base_torque, 40.0)
    assert c.mechanics == "three_dof"


def _set(line, i, value):
    f = line.split(",")
    f[i] = str(value)
    return ",".join(f)


def _shift_time(lines, start, ms):
    return lines[:start] + [_set(r, 1, int(r.split(",")[1]) + ms) for r in lines[start:]]


# edits of the log take all its lines (header first); data row k is lines[k]
@pytest.mark.parametrize(
    "edit_log, edit_map, where, fragment",
    [
        (
            lambda ls: _shift_time(ls, 101, 200),
            None,
            "run.csv",
            "column 'ART_RAW' (mapped to articulation_cmd_deg): no sample between t = 124.446 s and 124.656 s, a gap "
            "of 0.21 s is longer than max_gap 0.05 s",
        ),
        (
            lambda ls: ls[:50] + [ls[51], ls[50]] + ls[52:],
            None,
            "run.csv",
            "column 't_ms' (time): value 123946 at data row 51 does not increase after 123956 at data row 50",
        ),
        (
            lambda ls: ls[:30] + [_set(ls[30], 2, "70.0")] + ls[31:],
            None,
            "run.csv",
            "column 'VehSpd' (mapped to speed_kmh): value 70 km/h at data row 30 is outside the allowed range -45 to "
            "60 km/h",
        ),
        (
            lambda ls: ls[:10] + [_set(ls[10], 3, 9999)] + ls[11:],
            None,
            "run.csv",
            "value 59.99 deg (raw 9999) at data row 10 is outside the allowed range -50 to 50 deg",
        ),
        (
            lambda ls: [ls[0].replace("VehSpd", "Speed")] + ls[1:],
            None,
            "run.csv",
            "column 'VehSpd' (mapped to speed_kmh in",
        ),
        (
            lambda ls: ls[:5] + [_set(ls[5], 0, "abc")] + ls[6:],
            None,
            "run.csv",
            "column 'EngSpd', data row 5: value 'abc' is not a number",
        ),
        (
            None,
            lambda m: m.replace("[columns.speed_kmh]", "[columns.tire_friction]"),
            "map.toml",
            "key 'columns.speed_kmh' is missing",
        ),
        (None, lambda m: m.replace('unit = "km/h"', 'unit = "bar"'), "map.toml", "unit 'bar' does not fit"),
        (
            None,
            lambda m: m.replace('source = "test: the native cycle written as a CAN export"\n', ""),
            "map.toml",
            "key 'source' is missing",
        ),
        (None, lambda m: "sample_rate = 100\n" + m, "map.toml", "key 'sample_rate' is not a log mapping key"),
        (None, lambda m: m.replace('log = "run.csv"', 'log = "nope.csv"'), "nope.csv", "log file does not exist"),
    ],
)
def test_log_errors(pair, edit_log, edit_map, where, fragment):
    _, log, mapping = pair
    if edit_log:
        log.write_text("\n".join(edit_log(log.read_text().splitlines())) + "\n")
    if edit_map:
        mapping.write_text(edit_map(mapping.read_text()))
    with pytest.raises(InputError) as exc:
        resolve_cycle(str(mapping))
    msg = str(exc.value)
    assert fragment in msg
    assert where in msg
    assert "\n" not in msg


@pytest.mark.slow
def test_log_simulates_like_native(pair, dc_pump):
    """dc_pump on the native cycle and on the same cycle imported as a log: the same summary,
    within the adaptive solver's error control. The log's columns are the native ones to 1e-11
    (test_log_equals_native), not bit for bit (its units are converted), and a rounding
    difference can flip one accept decision and send the rest of the run along other steps
    (docs/solver.md): measured 2.2e-6 of the shaft energy on the largest energy difference, 9.5e-4
    relative on the other figures (extrema and margins are taken at the steps)."""
    from effcompare import cases as study
    from effcompare.solver import SolverOptions

    native, _, mapping = pair
    arch, ps = dc_pump
    opts = SolverOptions(record=False)  # same arch, same shapes: one compile serves both
    rows = [
        study.simulate_case(study.Case("dc_pump", arch, ps, c), opts)[0]
        for c in (load_cycle(native), resolve_cycle(str(mapping)))
    ]
    a, b = rows
    assert a["status"] == b["status"] == "ok", (a["reason"], b["reason"])
    shaft = a["shaft_energy_J"]
    assert shaft > 10.0  # it did steer
    for k, v in a.items():
        if not isinstance(v, float) or not np.isfinite(v) or k.startswith("solver_") or "residual" in k:
            continue  # the steps themselves, and the balances' rounding
        if k.endswith("_J"):  # every energy within the error control of the steering's shaft energy
            assert abs(b[k] - v) <= 1e-5 * shaft, k
        else:
            assert b[k] == pytest.approx(v, rel=2e-3, abs=1e-9), k
    assert abs(a["balance_residual_rel"]) < 1e-6 and abs(b["balance_residual_rel"]) < 1e-6
