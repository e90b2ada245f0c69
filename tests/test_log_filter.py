"""A log's low-pass filter (``filter_hz`` in the mapping file, effcompare/logs.py) and the CPU-time
estimate and refusal before a run (effcompare/bounds.py, ``--max-cpu-hours``).

The logs are generated: a standstill steering motion with sensor noise (the seed is printed). One
compiled program serves the step-count test (the raw and the filtered log have the same rows);
every other test ends before any compile.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import butter, sosfiltfilt

from effcompare.bounds import MAX_CPU_HOURS, estimate_cpu_seconds, input_reversals
from effcompare.cli import main
from effcompare.errors import InputError
from effcompare.logs import FILTER_ORDER, load_log

SEED = int(os.environ.get("EFFCOMPARE_FILTER_SEED", "20261218"))
RATE = 100.0  # [Hz] the logger's rate
DURATION = 3.0  # [s]


def _signals(seed: int = SEED) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t [s], articulation [deg], engine speed [rpm]) of a noisy log: one turn to 15 deg and back
    at standstill, 0.02 deg and 2 rpm of sensor noise (the shift log's, scripts/make_shift_log.py)."""
    print(f"noisy log seed {seed} (EFFCOMPARE_FILTER_SEED)")
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, DURATION + 0.5 / RATE, 1.0 / RATE)
    art = 15.0 * np.sin(np.pi * t / DURATION) ** 2 + rng.normal(0.0, 0.02, t.size)
    rpm = 1500.0 + rng.normal(0.0, 2.0, t.size)
    return t, np.round(art, 2), np.round(rpm, 1)


def _write(folder: Path, extra: str = "", name: str = "m.toml") -> Path:
    """The log (run.csv, written once per folder) and a mapping with ``extra`` lines."""
    log = folder / "run.csv"
    if not log.exists():
        t, art, rpm = _signals()
        lines = ["t_ms,ART,VehSpd,EngSpd"] + [f"{round(ti * 1e3)},{a:.2f},0,{n:.1f}"
                                            for ti, a, n in zip(t, art, rpm, strict=True)]
        log.write_text("\n".join(lines) + "\n", encoding="utf-8")
    mapping = folder / name
    mapping.write_text(
        f'log = "run.csv"\nname = "noisy"\nsource = "test: a generated noisy log"\nmechanics = "one_dof"\n{extra}\n'
        '[columns.time_s]\ncolumn = "t_ms"\nunit = "ms"\n[columns.articulation_cmd_deg]\ncolumn = "ART"\nunit = "deg"\n'
        '[columns.speed_kmh]\ncolumn = "VehSpd"\nunit = "km/h"\n[columns.engine_speed_rpm]\ncolumn = "EngSpd"\n'
        'unit = "rpm"\n', encoding="utf-8")
    return mapping


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> tuple[Path, Path]:
    """(raw mapping, mapping with filter_hz = 2.0) of one generated noisy log."""
    folder = tmp_path_factory.mktemp("noisy")
    return _write(folder), _write(folder, "filter_hz = 2.0", "filtered.toml")


def test_the_filtered_columns_are_scipys_zero_phase_butterworth_of_the_raw_ones(logs):
    raw, filtered = (load_log(m) for m in logs)
    _, art, rpm = _signals()
    sos = butter(FILTER_ORDER, 2.0, btype="low", output="sos", fs=RATE)
    assert np.allclose(np.degrees(raw.articulation_cmd), art, rtol=0, atol=1e-12)  # unfiltered: as logged
    assert np.allclose(np.degrees(filtered.articulation_cmd), sosfiltfilt(sos, art), rtol=0, atol=1e-9)
    assert np.allclose(filtered.engine_speed * 30 / math.pi, sosfiltfilt(sos, rpm), rtol=0, atol=1e-9)
    assert np.array_equal(filtered.speed, raw.speed) and np.array_equal(filtered.time, raw.time)
    assert "filtered" not in raw.header
    note = filtered.describe()["filtered"]
    assert "low-pass filtered at 2 Hz" in note and "sosfiltfilt" in note and "on a 10 ms grid" in note
    # the noise is what the filter takes out: the input reversals (the estimate's corners) go
    count = {k: input_reversals({"articulation_cmd": c.articulation_cmd, "engine_speed": c.engine_speed})
             for k, c in (("raw", raw), ("filtered", filtered))}
    assert count["raw"] > 0.5 * raw.time.size and count["filtered"] == 0, count


def test_a_filter_on_a_coarser_resample_grid_filters_at_the_logs_rate_first(tmp_path):
    m = _write(tmp_path, 'filter_hz = "2 Hz"\nresample_interval = "50 ms"')
    c = load_log(m)
    _, art, _ = _signals()
    sos = butter(FILTER_ORDER, 2.0, btype="low", output="sos", fs=RATE)
    assert c.time.size == round(DURATION / 0.05) + 1
    assert np.allclose(np.degrees(c.articulation_cmd), sosfiltfilt(sos, art)[::5], rtol=0, atol=1e-9)


def test_the_filter_lowers_the_step_count_and_keeps_the_energy(logs):
    from effcompare import cases as study

    rows = {}
    for label, m in zip(("raw", "filtered"), logs, strict=True):
        row, _, _ = study.simulate_case(study.resolve_case("dc_pump", str(m), {}))
        assert row["status"] == "ok", row["reason"]
        rows[label] = row
    raw, filt = rows["raw"], rows["filtered"]
    print({k: (r["solver_steps"], r["actuator_work_J"], r["shaft_energy_J"]) for k, r in rows.items()})
    assert filt["solver_steps"] < 0.7 * raw["solver_steps"]
    # the motion is the same turn: the actuator work and the shaft energy agree within the noise's
    # share of them (0.2 % and 0.03 % at the default seed)
    assert filt["actuator_work_J"] == pytest.approx(raw["actuator_work_J"], rel=0.02)
    assert filt["shaft_energy_J"] == pytest.approx(raw["shaft_energy_J"], rel=0.02)


@pytest.mark.parametrize("value, says", [
    ("0", "value 0 is not allowed, it must be a finite frequency > 0 Hz"),
    ("-1.5", "value -1.5 is not allowed"),
    ("inf", "value inf is not allowed"),
    ("nan", "value nan is not allowed"),
    ("true", "value True is not a frequency"),
    ('"fast"', "filter_hz"),
    ('"2 m"', "filter_hz"),
    ("[2.0]", "value [2.0] is not a frequency"),
    ("50.0", "value 50 Hz is not allowed, it must be below 50 Hz (half the rate of the 10 ms grid"),
])
def test_a_bad_filter_value_is_refused_naming_the_file_key_and_value(tmp_path, capsys, value, says):
    m = _write(tmp_path, f"filter_hz = {value}")
    assert main(["simulate", "-a", "dc_pump", "-c", str(m), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and str(m) in err and "filter_hz" in err and says in err, err
    assert not (tmp_path / "out").exists()


def test_a_log_too_short_for_the_filter_is_refused(tmp_path):
    m = _write(tmp_path, 'filter_hz = 2.0\nend = "0.05 s"')
    with pytest.raises(InputError, match="too few to filter"):
        load_log(m)


def test_a_run_over_the_cpu_bound_is_refused_before_it_starts(logs, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["simulate", "-a", "dc_pump", "-c", str(logs[0]), "--max-cpu-hours", "1e-5", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "effcompare: error: the run would take about" in err, err
    assert "more than the bound of 1e-05 CPU-hours" in err and "--max-cpu-hours" in err
    assert "filter_hz = 2.0" in err and "cycle 'noisy' turns back at" in err  # the noise, and what removes it
    assert not out.exists()
    # the filtered log has no noise to name: the message says only the other ways
    assert main(["simulate", "-a", "dc_pump", "-c", str(logs[1]), "--max-cpu-hours", "1e-6", "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "more than the bound of 1e-06 CPU-hours" in err and "filter_hz" not in err and "start/end" in err, err


@pytest.mark.parametrize("value", ["0", "-1", "nan", "hours"])
def test_a_bad_cpu_bound_is_refused(tmp_path, capsys, value):
    assert main(["simulate", "-a", "dc_pump", "-c", "static_loading", "--max-cpu-hours", value,
                 "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert f"--max-cpu-hours {value!r} is not allowed" in err and "\n" not in err, err


def test_the_estimate_refuses_a_noisy_shift_and_passes_the_built_in_cycles():
    from effcompare.cycles import builtin_cycles, load_cycle

    rng = np.random.default_rng(SEED)
    print(f"shift noise seed {SEED}")
    n = 8 * 3600 * 100 + 1  # 8 hours at 100 Hz
    art = np.radians(np.round(rng.normal(0.0, 0.02, n), 2))
    rpm = (1500.0 + np.round(rng.normal(0.0, 2.0, n), 1)) * math.pi / 30
    noisy = input_reversals({"articulation_cmd": art, "engine_speed": rpm})
    shift = estimate_cpu_seconds([("dc_pump", 8 * 3600.0, n, noisy)])
    smooth = estimate_cpu_seconds([("dc_pump", 8 * 3600.0, n, 0)])
    assert noisy > 0.5 * n and shift > 2 * smooth  # the noise's reversals dominate the estimate
    assert smooth > MAX_CPU_HOURS * 3600  # a smooth 8-hour run still takes the flag that raises the bound
    every = []
    for path in builtin_cycles().values():
        c = load_cycle(path)
        r = input_reversals({"articulation_cmd": c.articulation_cmd, "engine_speed": c.engine_speed, "speed": c.speed})
        every += [(a, c.duration, c.time.size, r) for a in ("dc_pump", "valve_hydrostatic", "electric", "not_listed")]
    assert estimate_cpu_seconds(every) < MAX_CPU_HOURS * 3600  # compare on all of them runs


def test_the_manifest_states_the_filter_and_the_estimate(logs, tmp_path, monkeypatch):
    from effcompare import cases as study
    from effcompare.api import run_matrix
    from effcompare.solver import SolverOptions

    def no_run(cases, options, n_workers):  # the manifest is what is checked: no simulation
        return iter(())

    monkeypatch.setattr(study, "simulate_cases", no_run)
    man = run_matrix(["dc_pump"], [str(logs[1])], {}, SolverOptions()).manifest
    assert man["cycles"]["noisy"]["filtered"].startswith("articulation_cmd_deg, speed_kmh, engine_speed_rpm low-pass")
    assert any("low-pass filtered at 2 Hz" in n for n in man["notes"])
    est = man["cpu_estimate"]
    assert est["max_cpu_hours"] == MAX_CPU_HOURS and est["input_reversals"] == {"noisy": 0}
    assert 0 < est["estimated_cpu_s"] < 60
    json.dumps(man)
