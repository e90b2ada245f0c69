"""The command line: the contract's files, and bad input -> exit 2 with one sentence, no traceback."""

import json

import pandas as pd
import pytest

from effcompare.cases import SUMMARY_COLUMNS, TIMESERIES_COMMON, TIMESERIES_HYDRAULIC, TIMESERIES_TRAVEL
from effcompare.cli import main


def _run(capsys, *argv):
    code = main(list(argv))
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.mark.parametrize(
    "argv, fragment",
    [
        (["simulate", "-a", "dc_pmp", "-c", "static_loading"], "dc_pump"),
        (["simulate", "-a", "dc_pump", "-c", "static_lodaing"], "static_loading"),
        (["simulate", "-a", "dc_pump", "-c", "static_loading", "--set", "pump.displacement=-18"], "greater than 0"),
        (["simulate", "-a", "dc_pump", "-c", "static_loading", "--set", "pump.displacement=25 bar"], "does not fit"),
        (["simulate", "-a", "dc_pump", "-c", "static_loading", "--set", "pump.displacment=18"], "pump.displacement"),
        (["simulate", "-a", "dc_pump", "-c", "static_loading", "--set", "pump.displacement"], "PATH=VALUE"),
        (["compare", "-a", "dc_pump", "-c", "static_loading", "--set", "nothing.here=1"], "nothing.here"),
        (["compare", "-a", "dc_pump", "-c", "static_loading", "--baseline", "electric"], "--baseline 'electric'"),
        (["simulate", "-a", "dc_pump", "-c", "static_loading", "--set", "engine.governor=isochronous"],
         "engine.governor"),
        (["report", "/nonexistent/folder"], "results folder"),
        (["simulate", "-a", "dc_pump", "-c", "static_loading", "--rtol=-1e-3"], "--rtol"),
        (["simulate", "-a", "dc_pump", "-c", "static_loading", "--rtol", "0.5"], "below 0.1"),
        (["simulate", "-a", "dc_pump", "-c", "static_loading", "--solver", "fixed", "--dt", "0"], "--dt"),
    ],
)
def test_bad_input_exit_2(capsys, argv, fragment):
    code, out, err = _run(capsys, *argv)
    assert code == 2
    assert "Traceback" not in err
    assert fragment in err
    assert len(err.strip().splitlines()) == 1


def test_malformed_cycle_file_exit_2(capsys, tmp_path):
    f = tmp_path / "mine.csv"
    f.write_text(
        "# name: mine\n# source: test\ntime_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm\n0,0,0,1500\n0,5,0,1500\n"
    )
    code, _, err = _run(capsys, "simulate", "-a", "dc_pump", "-c", str(f))
    assert code == 2 and str(f) in err and "time_s" in err and "Traceback" not in err


def test_list_shows_paths_units_sources(capsys):
    code, out, _ = _run(capsys, "list")
    assert code == 0
    assert "pump.displacement" in out and "cm^3/rev" in out and "paper Table 2" in out
    assert "charge_pump.displacement" in out
    assert "static_loading" in out and "lane_change_20kmh" in out
    assert "[range 0.7..1.3: assumption: the map is synthetic" in out  # pump.loss_scale's range and its reason
    assert "[fixed: a sizing axis: the study sizes it]" in out  # charge_pump.displacement, held out of the study


def test_simulate_writes_the_contract_files(capsys, tmp_path):
    d = tmp_path / "run"
    code, out, err = _run(capsys, "simulate", "-a", "dc_pump", "-c", "lane_change_20kmh", "-o", str(d),
                          "--set", "pump.displacement=20 cm^3/rev")
    assert code == 0, err
    summary = pd.read_csv(d / "summary.csv")
    assert list(summary.columns[: len(SUMMARY_COLUMNS)]) == list(SUMMARY_COLUMNS)
    assert summary.status[0] == "ok"
    ts = pd.read_csv(d / "timeseries" / "dc_pump__lane_change_20kmh.csv")
    for c in (*TIMESERIES_COMMON, *TIMESERIES_HYDRAULIC, *TIMESERIES_TRAVEL, "p_LP_bar", "swash_frac"):
        assert c in ts.columns, c
    assert len(ts) >= 100 * 8  # at least 100 samples per simulated second
    man = json.loads((d / "manifest.json").read_text())
    for k in ("command_line", "effcompare_version", "git_commit", "parameters_si", "inputs_sha256", "started",
              "finished", "platform", "solver"):
        assert k in man, k
    disp = man["parameters_si"]["dc_pump"]["pump.displacement"]
    assert disp["value"] == pytest.approx(20e-6 / (2 * 3.141592653589793))
    assert any(p.endswith("lane_change_20kmh.csv") for p in man["inputs_sha256"])
    assert (d / "report.html").exists() and (d / "report.md").exists()
    assert list((d / "figures").glob("*.png"))


def test_compilation_cache_switch(monkeypatch, tmp_path):
    """The CLI's persistent compilation cache: off with EFFCOMPARE_CACHE=0, the user's own
    JAX_COMPILATION_CACHE_DIR respected, else a folder under XDG_CACHE_HOME."""
    import jax

    from effcompare import programs
    from effcompare.workers import enable_compilation_cache

    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR", raising=False)
    monkeypatch.setenv("EFFCOMPARE_CACHE", "0")
    assert enable_compilation_cache() is None
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "mine"))
    assert enable_compilation_cache() == str(tmp_path / "mine")
    monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
    monkeypatch.setenv("EFFCOMPARE_CACHE", "1")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    monkeypatch.delenv("EFFCOMPARE_CACHE_DIR", raising=False)
    before = jax.config.jax_compilation_cache_dir
    try:
        folder = enable_compilation_cache()
        assert folder == str(tmp_path / "effcompare" / "jax")
        assert jax.config.jax_compilation_cache_dir == folder
        assert programs.store() == tmp_path / "effcompare" / "programs"  # the exported programs beside it
        monkeypatch.setenv("EFFCOMPARE_CACHE_DIR", str(tmp_path / "own"))
        assert enable_compilation_cache() == str(tmp_path / "own" / "jax")
        assert programs.store() == tmp_path / "own" / "programs"
        monkeypatch.setenv("EFFCOMPARE_PROGRAM_CACHE", "0")  # the program store alone off
        assert enable_compilation_cache() == str(tmp_path / "own" / "jax") and programs.store() is None
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
        programs.disable()


def test_compare_on_worker_processes_equals_in_process(capsys, tmp_path):
    """Two architectures (two batches) on two spawned workers: the same summary as in-process."""
    cyc = tmp_path / "ramp.csv"
    cyc.write_text(
        "# name: ramp\n# source: test: a 1 s ramp to 10 deg and a hold\n# mechanics: one_dof\n"
        "time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm,engine_base_torque_Nm\n"
        "0,0,0,1500,0\n0.2,0,0,1500,0\n1.0,10,0,1500,0\n1.5,10,0,1500,0\n"
    )
    frames = {}
    for w in ("1", "2"):
        out = tmp_path / f"w{w}"
        code, _, err = _run(capsys, "compare", "-a", "dc_pump", "-a", "electric", "-c", str(cyc), "-o", str(out),
                            "--workers", w)
        assert code == 0, err
        frames[w] = pd.read_csv(out / "summary.csv")
    a, b = frames["1"], frames["2"]
    assert list(a.architecture) == list(b.architecture) and list(a.status) == list(b.status)
    for k in ("shaft_energy_J", "fuel_g", "tracking_max_deg", "solver_steps"):
        pd.testing.assert_series_equal(a[k], b[k], rtol=1e-12)
    assert _run(capsys, "compare", "-a", "dc_pump", "-c", str(cyc), "--workers", "none")[0] == 2
