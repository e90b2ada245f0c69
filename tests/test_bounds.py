"""Bounded work (effcompare/bounds.py): what a run takes on is checked before the first simulation.

Every test here ends before any compile (bad input, or the options a run would get).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from effcompare.bounds import MAX_DURATION_S, MAX_RECORDED_SAMPLES, estimate_bytes, recording_options
from effcompare.cli import main
from effcompare.solver import SolverOptions


def _cycle(path: Path, rows: str) -> Path:
    path.write_text("# name: c\n# source: a test\n# mechanics: one_dof\n"
                    "time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm\n" + rows, encoding="utf-8")
    return path


def _tree(root: Path) -> set[Path]:
    return set(root.rglob("*"))


def test_a_two_row_cycle_of_a_million_seconds_is_refused_at_once(tmp_path, capsys):
    cyc = _cycle(tmp_path / "long.csv", "0,0,0,1500\n1e6,5,0,1500\n")
    before = _tree(tmp_path)
    assert main(["simulate", "-a", "dc_pump", "-c", str(cyc), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "lasts 1e+06 s, longer than the 43200 s (12 h)" in err and "split it" in err and "\n" not in err
    assert _tree(tmp_path) == before


def test_a_log_resampled_to_too_many_rows_is_refused_before_the_grid_is_built(tmp_path, capsys):
    (tmp_path / "log.csv").write_text("t,a,v,n\n0,0,0,1500\n0.05,1,0,1500\n0.1,0,0,1500\n", encoding="utf-8")
    (tmp_path / "m.toml").write_text(
        'log = "log.csv"\nsource = "test"\nresample_interval = "1 ns"\n'
        '[columns.time_s]\ncolumn = "t"\nunit = "s"\n[columns.articulation_cmd_deg]\ncolumn = "a"\nunit = "deg"\n'
        '[columns.speed_kmh]\ncolumn = "v"\nunit = "km/h"\n[columns.engine_speed_rpm]\ncolumn = "n"\nunit = "rpm"\n',
        encoding="utf-8")
    assert main(["simulate", "-a", "dc_pump", "-c", str(tmp_path / "m.toml"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "100,000,001 rows, more than the 4,194,304" in err and "coarser resample_interval" in err


def test_a_long_cycle_is_recorded_at_a_coarser_interval_and_says_so():
    shift = 8 * 3600.0
    o = recording_options(SolverOptions(), shift)
    assert o.output_interval == 0.2 and shift / o.output_interval <= MAX_RECORDED_SAMPLES
    assert o.max_steps_per_sample == 4000 * 20  # the same attempts per simulated second before a stall
    short = SolverOptions()
    assert recording_options(short, 600.0) is short  # 60,000 samples: as asked
    sweep = SolverOptions(record=False)
    assert recording_options(sweep, shift) is sweep  # no time series: nothing to decimate
    assert MAX_DURATION_S >= shift
    # the recorded series of the 8-hour cycle at 10 ms would dominate the estimate; decimated they do not
    full = estimate_bytes([(shift, 2_880_000)], short)
    assert estimate_bytes([(shift, 2_880_000)], o) < full / 4


def test_a_run_that_does_not_fit_the_memory_is_refused_with_both_numbers(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("EFFCOMPARE_MEMORY_AVAILABLE", str(512 * 2**20))
    cyc = _cycle(tmp_path / "c.csv", "0,0,0,1500\n1,2,0,1500\n")
    before = _tree(tmp_path)
    assert main(["simulate", "-a", "dc_pump", "-c", str(cyc), "-o", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert "the run would need about 0.9 GiB of memory and 0.5 GiB is available" in err, err
    assert "--output-interval" in err and "\n" not in err
    assert _tree(tmp_path) == before


def test_a_file_too_large_to_read_is_refused_before_reading_it(tmp_path, capsys, monkeypatch):
    # a 27 kB file takes about 32 x 27 kB = 0.86 MB to read (IMPORT_BYTES_PER_FILE_BYTE): 0.5 MiB is too little
    monkeypatch.setenv("EFFCOMPARE_MEMORY_AVAILABLE", str(2**19))
    cyc = _cycle(tmp_path / "c.csv", "".join(f"{k},0,0,1500\n" for k in range(2000)))
    assert main(["simulate", "-a", "dc_pump", "-c", str(cyc), "-o", str(tmp_path / "out")]) == 2
    assert "reading it takes about" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["0", "-0.01", "nan", "1e9"])
def test_output_interval_out_of_range_is_bad_input(tmp_path, capsys, value):
    assert main(["simulate", "-a", "dc_pump", "-c", "static_loading", "--output-interval", value,
                 "-o", str(tmp_path / "o")]) == 2
    assert "--output-interval" in capsys.readouterr().err


def test_a_grid_over_the_bound_gives_its_size_and_time(tmp_path, capsys):
    assert main(["size", "-a", "dc_pump", "-c", "static_loading", "--grid", "pump.displacement=10:30:2000",
                 "--grid", "relief.cracking=200:280:1000", "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "2,000,000 variants" in err and "more than the bound of 1,000,000" in err
    assert "(about 1.33 h at the measured 0.21 ms per variant and simulated second" in err, err


def test_a_sweep_that_does_not_fit_the_memory_is_refused_before_it_runs(tmp_path, capsys, monkeypatch):
    monkeypatch.setenv("EFFCOMPARE_MEMORY_AVAILABLE", str(4 * 2**30))
    grid = ["--grid", "pump.displacement=10:30:1000", "--grid", "relief.cracking=200:280:500"]  # 500,000 variants
    before = _tree(tmp_path)
    assert main(["size", "-a", "dc_pump", "-c", "static_loading", *grid, "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "the run would need about" in err and "4.0 GiB is available" in err and "--chunk" in err, err
    assert _tree(tmp_path) == before


def test_the_sweep_estimate_grows_with_the_batch_the_processes_and_the_rows():
    from effcompare.bounds import estimate_sweep_bytes

    one = estimate_sweep_bytes(512, [(11.2, 1121)], 64, 1)
    assert estimate_sweep_bytes(512, [(11.2, 1121)], 512, 1) > one  # a larger batch per call
    assert estimate_sweep_bytes(512, [(11.2, 1121)], 64, 2) > 2 * one - 2**20  # a base and a batch per worker
    assert estimate_sweep_bytes(512, [(11.2, 1121)] * 2, 64, 1) > one  # a row per variant and cycle
    assert estimate_sweep_bytes(512, [(11.2, 1121)], 64, 4, remote=True) < one + 2**20  # the cluster's, not here
