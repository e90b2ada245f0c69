"""Report: figures, report.md and report.html rebuilt from a synthetic run folder."""

import base64
import json
import re
import subprocess
import sys

import numpy as np
import pandas as pd
import pytest

from effcompare.errors import InputError
from effcompare.report import build_report

CATS = ("pump_volumetric", "pump_torque", "throttling", "relief", "charge", "line", "friction", "electric",
        "mechanical")
ARCHS = ("dc_pump", "electric_ehs")
CYCLES = {"static_loading": "one_dof", "lane_change_20kmh": "three_dof"}
FAILED_REASON = "the simulation diverged (non-finite state) at t = 3.2 s"
INFEASIBLE_REASON = "largest articulation error 4.1 deg exceeds tracking_max 3 deg"
ASSUMED = {
    "dc_pump": ("cylinder.stroke", "cylinder.dead_volume", "pump.loss_map", "requirements.low_pressure_min"),
    "electric_ehs": ("motor.winding_resistance", "requirements.tracking_max"),
}
PAPER = {"dc_pump": ("pump.displacement", "cylinder.bore"), "electric_ehs": ("cylinder.bore",)}


def _manifest():
    params = {}
    for arch in ARCHS:
        src = "Assumption: domain notes 250-350 mm"
        p = {name: {"value": 0.32, "unit": "m", "source": src} for name in ASSUMED[arch]}
        p.update({name: {"value": 1.8e-5, "unit": "m^3/rev", "source": "paper Table 2"} for name in PAPER[arch]})
        p["vehicle.length"] = {"value": 2.5, "unit": "m", "source": "domain notes"}
        params[arch] = p
    params["dc_pump"]["pump.loss_map"] = {"value": "data/map.csv", "unit": "file",
                                          "source": "synthetic loss map (assumption)", "sha256": "ab" * 32}
    return {
        "command_line": ["effcompare", "compare", "dc_pump", "electric_ehs",
                         "--cycles", "static_loading,lane_change_20kmh"],
        "effcompare_version": "0.1.0",
        "git_commit": None,
        "started": "2024-01-01T10:00:00+00:00",
        "finished": "2024-01-01T10:01:00+00:00",
        "platform": {"python": "3.12.0", "system": "Linux", "machine": "x86_64", "jax": "0.4.30", "devices": ["cpu"]},
        "solver": {"method": "ROS2", "step_s": 1e-4, "output_interval_s": 0.01,
                   "energy_quadrature": "trapezoidal", "balance_tolerance": 0.005},
        "cycles": {
            name: {"name": name, "duration_s": 10.0, "mechanics": mech,
                   "speed_kmh": [0.0, 0.0] if mech == "one_dof" else [20.0, 20.0],
                   "articulation_deg": [-35.0, 35.0], "engine_rpm": [1500.0, 1500.0],
                   "source": f"reference study ({name})"}
            for name, mech in CYCLES.items()
        },
        "inputs_sha256": {"architectures/dc_pump.toml": "cd" * 32},
        "parameters_si": params,
        "controllers": {
            "dc_pump": {"schedule": "tuned", "gains": {
                "control.table.flow_gain_2": {"value": 8.0, "unit": "L/min/deg", "source": "tuned", "origin": "file"},
                "control.pressure_feedback": {"value": 0.1, "unit": "L/min/bar", "source": "s", "origin": "override"}}},
            "electric_ehs": {"schedule": None, "gains": {
                "control.gain": {"value": 12.5, "unit": "kN*m/deg", "source": "tuned by effcompare tune on x",
                                 "origin": "tuned"}}},
        },
        "limitations": ["Steering only: the engine map is a single efficiency.", "No thermal effects."],
    }


def _row(arch, cycle, variant=0, status="ok", reason="", scale=1.0):
    losses = {c: 0.0 for c in CATS}
    if arch == "dc_pump":
        losses.update(pump_volumetric=1500.0, pump_torque=2500.0, throttling=800.0, line=300.0, friction=400.0)
    else:
        losses.update(electric=1800.0, mechanical=600.0, friction=400.0, line=100.0)
    losses = {k: v * scale for k, v in losses.items()}
    work, stored, resid = 4000.0 * scale, 50.0, 2.0
    shaft = work + sum(losses.values()) + stored + resid
    hydraulic = arch == "dc_pump"
    return {
        "architecture": arch, "cycle": cycle, "variant": variant, "status": status, "reason": reason,
        "duration_s": 10.0, "shaft_energy_J": shaft, "actuator_work_J": work,
        **{f"loss_{c}_J": v for c, v in losses.items()},
        "stored_energy_change_J": stored, "balance_residual_J": resid,
        "fuel_g": shaft / 1e4, "fuel_L": shaft / 1e4 / 840.0, "machine_fuel_g": 120.0,
        "steering_efficiency": work / shaft, "tracking_rms_deg": 0.4, "tracking_max_deg": 1.1,
        "peak_pressure_bar": 160.0 if hydraulic else np.nan, "min_low_pressure_bar": 18.0 if hydraulic else np.nan,
        "peak_shaft_power_W": 9000.0, "balance_residual_rel": resid / shaft,
        "fuel_L_per_h": shaft / 1e4 / 840.0 * 360.0,
        "peak_motor_current_A": np.nan if hydraulic else 180.0, "peak_bus_power_W": np.nan if hydraulic else 8000.0,
    }


def _timeseries(arch, cycle):
    t = np.linspace(0.0, 10.0, 501)
    cmd = 35.0 * np.sin(2 * np.pi * t / 10.0)
    ang = 35.0 * np.sin(2 * np.pi * (t - 0.1) / 10.0)
    d = {
        "time_s": t, "articulation_cmd_deg": cmd, "articulation_deg": ang,
        "articulation_rate_deg_s": np.gradient(ang, t),
        "speed_kmh": np.full_like(t, 20.0 if CYCLES[cycle] == "three_dof" else 0.0),
        "engine_speed_rpm": np.full_like(t, 1500.0), "actuator_position_m": 0.001 * ang,
        "actuator_velocity_m_s": np.gradient(0.001 * ang, t), "actuator_force_N": 40e3 * np.sin(2 * np.pi * t / 10.0),
        "shaft_power_W": 4000.0 + 3000.0 * np.abs(np.cos(2 * np.pi * t / 10.0)),
        "fuel_rate_g_s": np.full_like(t, 0.2),
    }
    d.update({f"loss_{c}_W": np.full_like(t, 100.0) for c in CATS})
    if arch == "dc_pump":
        d.update(p_A_bar=20 + 140 * np.clip(np.sin(2 * np.pi * t / 10.0), 0, None),
                 p_B_bar=20 + 140 * np.clip(-np.sin(2 * np.pi * t / 10.0), 0, None),
                 pump_flow_lpm=20 * np.cos(2 * np.pi * t / 10.0), p_LP_bar=np.full_like(t, 18.0),
                 swash_frac=np.cos(2 * np.pi * t / 10.0))
    else:
        d.update(motor_current_A=150 * np.sin(2 * np.pi * t / 10.0),
                 motor_speed_rpm=2000 * np.cos(2 * np.pi * t / 10.0),
                 bus_power_W=5000 + 2000 * np.sin(2 * np.pi * t / 5.0))
    if CYCLES[cycle] == "three_dof":
        d.update(yaw_rate_deg_s=5 * np.sin(t), lateral_velocity_m_s=0.1 * np.sin(t), slip_front_deg=2 * np.sin(t),
                 slip_rear_deg=1.5 * np.sin(t - 0.2), tire_force_front_N=8e3 * np.sin(t),
                 tire_force_rear_N=6e3 * np.sin(t - 0.2))
    return pd.DataFrame(d)


def make_run(root):
    root.mkdir(parents=True, exist_ok=True)
    (root / "manifest.json").write_text(json.dumps(_manifest(), indent=2))
    rows = [
        _row("dc_pump", "static_loading"),
        _row("dc_pump", "static_loading", variant=1, scale=1.3),
        _row("electric_ehs", "static_loading", status="infeasible", reason=INFEASIBLE_REASON, scale=0.8),
        _row("dc_pump", "lane_change_20kmh", scale=0.5),
        _row("electric_ehs", "lane_change_20kmh", status="failed", reason=FAILED_REASON),
    ]
    rows[-1].update({k: np.nan for k in rows[-1] if k.endswith("_J")})
    pd.DataFrame(rows).to_csv(root / "summary.csv", index=False)
    (root / "timeseries").mkdir()
    for arch, cycle in (("dc_pump", "static_loading"), ("electric_ehs", "static_loading"),
                        ("dc_pump", "lane_change_20kmh")):
        _timeseries(arch, cycle).to_csv(root / "timeseries" / f"{arch}__{cycle}.csv", index=False)
    return root


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    run = make_run(tmp_path_factory.mktemp("run") / "compare-20240101-100000")
    return run, build_report(run)


def test_expected_files_exist(built):
    run, out = built
    assert set(out) == {"figures", "report_md", "report_html"}
    assert out["report_md"] == run / "report.md" and out["report_md"].is_file()
    assert out["report_html"] == run / "report.html" and out["report_html"].is_file()
    names = {p.name for p in out["figures"]}
    expected = {"energy_by_loss.png", "loss_flow__static_loading.png", "loss_flow__lane_change_20kmh.png",
                "overlay__static_loading.png", "overlay__lane_change_20kmh.png",
                "timeseries__dc_pump__static_loading.png", "timeseries__electric_ehs__static_loading.png",
                "timeseries__dc_pump__lane_change_20kmh.png"}
    assert names == expected
    for p in out["figures"]:
        assert p.parent == run / "figures" and p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # atomic writes leave no temp files behind
    assert not [p for p in run.rglob("*") if ".tmp-" in p.name]


def test_report_says_which_controller_gains_ran(built):
    _, out = built
    md = out["report_md"].read_text(encoding="utf-8")
    assert "Controllers" in md
    line = next(row for row in md.splitlines() if "control.table.flow_gain_2" in row)
    assert "tuned (scheduled" in line and "= 8 L/min/deg" in line
    assert "control.pressure_feedback = 0.1 L/min/bar (override, --set)" in line
    assert any("control.gain = 12.5 kN*m/deg (tuned by effcompare tune)" in row and "tuned values" in row
               for row in md.splitlines())


def test_html_is_self_contained(built):
    run, out = built
    page = out["report_html"].read_text(encoding="utf-8")
    assert 'src="http' not in page and 'href="http' not in page
    assert "<script" not in page and "<link" not in page
    for p in out["figures"]:
        assert "data:image/png;base64," + base64.b64encode(p.read_bytes()).decode("ascii") in page
    assert page.count("data:image/png;base64,") == len(out["figures"])


def test_markdown_content(built):
    run, out = built
    md = out["report_md"].read_text(encoding="utf-8")
    for name in (*ARCHS, *CYCLES):
        assert name in md
    for _arch, names in ASSUMED.items():
        for name in names:
            assert name in md
    section = md.split("## Parameters and their sources")[1].split("## What the numbers")[0]
    assert "pump.displacement" in section  # every parameter is listed with its source, the paper's too
    assert "2 from the paper, 4 assumptions" in section
    assert "Novel Energy-Saving Steer-by-Wire System" in section  # the reference study named
    for p in out["figures"]:
        assert f"](figures/{p.name})" in md
    for ref in re.findall(r"\]\((figures/[^)]+)\)", md):
        assert (run / ref).is_file()
    assert "No thermal effects." in md
    assert "git_commit" not in md and "not recorded" in md
    # a row per architecture naming its controller and gains, overrides and tuned values marked
    gains = md.split("### Controllers")[1].split("###")[0]
    assert "tuned (scheduled, with its protections)" in gains and "(override, --set)" in gains


def test_status_not_ok_is_visible(built):
    run, out = built
    md = out["report_md"].read_text(encoding="utf-8")
    page = out["report_html"].read_text(encoding="utf-8")
    for text in (md, page):
        assert FAILED_REASON in text
        assert INFEASIBLE_REASON in text
    assert "**FAILED**" in md and "**INFEASIBLE**" in md
    assert 'class="status-failed"' in page and 'class="status-infeasible"' in page
    # the comparison skips non-ok rows and says so
    reading = md.split("## Reading the numbers")[1].split("## Figures")[0]
    assert "Not compared: `electric_ehs` (failed" in reading
    assert "`dc_pump` is the only architecture that finished ok" in reading


def test_variant_zero_is_compared(built):
    run, out = built
    md = out["report_md"].read_text(encoding="utf-8")
    shaft0 = _row("dc_pump", "static_loading")["shaft_energy_J"] / 1e3
    shaft1 = _row("dc_pump", "static_loading", variant=1, scale=1.3)["shaft_energy_J"] / 1e3
    energy = md.split("### Energy over the cycle")[1].split("###")[0]
    assert f"| {shaft0:.3f} |" in energy and f"{shaft1:.3f}" not in energy
    assert "### Variants" in md


def test_rebuild_is_repeatable(built):
    run, out = built
    again = build_report(run)
    assert [p.name for p in again["figures"]] == [p.name for p in out["figures"]]


def test_missing_manifest_is_input_error(tmp_path):
    run = make_run(tmp_path / "run")
    (run / "manifest.json").unlink()
    with pytest.raises(InputError, match="manifest.json") as exc:
        build_report(run)
    assert exc.value.file.endswith("manifest.json")
    assert not (run / "report.md").exists()


def test_missing_summary_is_input_error(tmp_path):
    run = make_run(tmp_path / "run")
    (run / "summary.csv").unlink()
    with pytest.raises(InputError, match="summary.csv"):
        build_report(run)


@pytest.mark.parametrize(
    "target, content, match",
    [
        ("manifest.json", "{not json", "not valid JSON"),
        ("manifest.json", "[1, 2]", "JSON object"),
        ("manifest.json", json.dumps({"cycles": []}), "cycles"),
        ("summary.csv", "", "empty"),
        ("summary.csv", "architecture,cycle\na,b\n", "status"),
        ("summary.csv", "architecture,cycle,status\n", "no rows"),
        ("summary.csv", "architecture,cycle,status\na,b,great\n", "status must be one of"),
        ("summary.csv", "architecture,cycle,status,shaft_energy_J\na,b,ok,lots\n", "not a number"),
    ],
)
def test_malformed_inputs_are_input_errors(tmp_path, target, content, match):
    run = make_run(tmp_path / "run")
    (run / target).write_text(content)
    with pytest.raises(InputError, match=match):
        build_report(run)


def test_single_architecture_single_cycle(tmp_path):
    run = make_run(tmp_path / "run")
    s = pd.read_csv(run / "summary.csv")
    s[(s.architecture == "dc_pump") & (s.cycle == "static_loading")].to_csv(run / "summary.csv", index=False)
    out = build_report(run)
    assert {p.name for p in out["figures"]} == {
        "energy_by_loss.png", "loss_flow__static_loading.png", "overlay__static_loading.png",
        "timeseries__dc_pump__static_loading.png"}


def test_report_does_not_import_the_simulation():
    code = ("import sys, effcompare.report.document, effcompare.report.sweep, effcompare.report.study; "
            "bad = [m for m in sys.modules if m.startswith(('effcompare.solver', 'effcompare.architectures', "
            "'effcompare.mechanics', 'effcompare.cases', 'effcompare.components'))]; print(bad)")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "[]"


def _mix_rows():
    rows = []
    for arch, scale, fuel_h in (("dc_pump", 360.0, 0.331), ("electric_ehs", 300.0, 0.275)):
        r = _row(arch, "weighted_mix", scale=scale)
        r.update(duration_s=3600.0, fuel_L_per_h=fuel_h, machine_fuel_L_per_h=7.7,
                 weights="static_loading=0.75;lane_change_20kmh=0.25")
        rows.append(r)
    return rows


def test_weighted_mix_is_reported(tmp_path):
    run = make_run(tmp_path / "run")
    man = json.loads((run / "manifest.json").read_text())
    man["weights"] = {"static_loading": 0.75, "lane_change_20kmh": 0.25}
    (run / "manifest.json").write_text(json.dumps(man))
    pd.DataFrame(_mix_rows()).to_csv(run / "mix.csv", index=False)
    md = build_report(run)["report_md"].read_text()
    assert "### Weighted working hour (mix.csv)" in md
    assert "static_loading 75 %, lane_change_20kmh 25 %" in md
    row = next(line for line in md.splitlines() if line.startswith("| `electric_ehs` | ok |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    shaft = _row("electric_ehs", "weighted_mix", scale=300.0)["shaft_energy_J"]
    assert cells[2] == f"{shaft / 3.6e6:.3f}"  # kWh per working hour
    assert cells[-3:] == ["0.275", "7.70", f"{100 * 0.275 / 7.7:.1f}"]
    assert ("`electric_ehs` burns the least steering fuel over the working hour, 0.275 L/h, 0.056 L/h "
            "(16.9 %) less than `dc_pump`.") in md
    html = (run / "report.html").read_text()
    assert "Weighted working hour" in html


def test_unusable_mix_is_named_and_the_report_still_built(tmp_path):
    run = make_run(tmp_path / "run")
    rows = _mix_rows()
    rows[0]["status"] = "bogus"
    pd.DataFrame(rows).to_csv(run / "mix.csv", index=False)
    md = build_report(run)["report_md"].read_text()
    assert "Weighted working hour" not in md
    assert "mix.csv could not be used" in md and "bogus" in md


def test_fmt_small_values():
    """A value the fixed form rounds to 0 shows 3 significant digits within three decades of the
    last digit shown; below that (rounding residue of the smooth valve laws, 1.8e-55 kJ) it reads 0."""
    from effcompare.report.document import fmt, kj

    assert fmt(12.34567) == "12.346"
    assert fmt(4e-5) == "4e-05"  # 0.04 J in a kJ column: small but real
    assert fmt(1e-6) == "1e-06"
    assert fmt(9e-7) == "0.000"
    assert kj(1.83e-52) == "0.000" and kj(-2.3e-9) == "0.000"  # no "-0.000"
    assert fmt(0.0) == "0.000" and fmt(None) == "–" and fmt(float("nan")) == "–"
    assert fmt(0.0004, decimals=4) == "0.0004"


def test_figures_drawn_by_two_processes_are_the_ones_drawn_by_one(tmp_path, monkeypatch):
    """The command line's report draws every second figure in a spawned process
    (report/figures.py): the same PNGs, byte for byte, and the same report as in one process."""
    from effcompare.report import figures
    from effcompare.report.document import load_run

    one, two = make_run(tmp_path / "one" / "run"), make_run(tmp_path / "two" / "run")  # the same folder name
    monkeypatch.setenv("EFFCOMPARE_REPORT_WORKERS", "1")
    out_one = build_report(one)
    monkeypatch.setenv("EFFCOMPARE_REPORT_WORKERS", "2")
    run = load_run(two)
    n_jobs = len(figures._jobs(run))
    assert n_jobs >= figures.PARALLEL_MIN_FIGURES and figures._second_process(run, n_jobs) == two
    out_two = build_report(two)
    assert [p.name for p in out_two["figures"]] == [p.name for p in out_one["figures"]]
    for a, b in zip(out_one["figures"], out_two["figures"], strict=True):
        assert a.read_bytes() == b.read_bytes(), a.name
    assert out_two["report_md"].read_text() == out_one["report_md"].read_text()
    assert out_two["report_html"].read_text() == out_one["report_html"].read_text()
    # the second process's part, run here: its share in report order, and nothing where the
    # folder no longer gives the figures that were planned
    whats = [j[1] for j in figures._jobs(run)]
    drawn = figures._draw_share(str(two), str(tmp_path / "share"), whats, [1, 3])
    assert drawn is not None and [d["path"].name for d in drawn] == [out_one["figures"][i].name for i in (1, 3)]
    assert figures._draw_share(str(two), str(tmp_path / "share"), whats[:-1], [1]) is None
