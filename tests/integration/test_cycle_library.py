"""The duty-cycle library: every built-in cycle on dc_pump, its headers, the fuel sanity check."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest

from effcompare.cycles import BUILTIN_DIR, builtin_cycles, load_cycle

ROOT = Path(__file__).resolve().parents[2]
LIBRARY = (
    "short_loading",
    "lock_to_lock_idle",
    "lock_to_lock_rated",
    "steady_turn_16kmh",
    "steady_cornering_10kmh",
    "steady_cornering_20kmh",
    "load_and_carry",
)
# Stated infeasibilities that are real findings: {cycle: fragment of the reason}; such a run may be
# ok (after a design change) or infeasible for exactly this reason, nothing else.
# lock_to_lock_rated: at 2600 rpm the pump's flow per unit swash is 1.7 x that at 1500 rpm, so the
# position loop is 1.7 x stiffer; breaking away from the -38 deg hold (tire wind-up reversed) the
# rod-side pressure overshoots to about 275 bar, just above the 274 bar relief opening (250 bar over
# the low side): the reference design's fixed controller gain wants scheduling with engine speed.
KNOWN_INFEASIBLE: dict[str, str] = {"lock_to_lock_rated": "reached the relief opening pressure"}
PUMP_DEG_S_PER_RPM = 18e-6 / 60.0 / (math.pi / 4 * 0.078**2) / 0.2 * 180.0 / math.pi  # ideal, piston side


def _script():
    spec = importlib.util.spec_from_file_location("make_duty_cycles", ROOT / "scripts" / "make_duty_cycles.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_library_is_what_the_script_writes(tmp_path, monkeypatch, capsys):
    mod = _script()
    monkeypatch.setattr(mod, "OUT", tmp_path)
    mod.main()
    for name in LIBRARY:
        assert (tmp_path / f"{name}.csv").read_text() == (BUILTIN_DIR / f"{name}.csv").read_text(), name


@pytest.mark.parametrize("name", LIBRARY)
def test_cycle_headers_and_limits(name):
    c = load_cycle(builtin_cycles()[name])
    assert c.name == name
    assert c.source and "assumption" in c.header  # what in it is assumption
    t, a = c.time, np.degrees(c.articulation_cmd)
    rpm = c.engine_speed * 30 / math.pi
    # the 18 cm^3/rev DC pump can follow the command at the cycle's engine speed (piston side, the slower)
    rate = np.abs(np.gradient(a, t))
    assert np.all(rate <= 0.75 * PUMP_DEG_S_PER_RPM * rpm + 1e-9)
    # rounded corners: the rate is acceleration-limited (no step in rate between rows)
    assert np.abs(np.diff(np.diff(a) / np.diff(t)) / np.diff(t)[1:]).max() <= 61.0
    if c.mechanics == "three_dof":
        assert np.abs(c.speed).min() * 3.6 >= 1.8
    if name == "lock_to_lock_idle":
        assert np.allclose(rpm, 800) and rate.max() <= 10.0 + 1e-6 < 14.4
        assert a.max() == pytest.approx(38.0) and a.min() == pytest.approx(-38.0)
    if name == "short_loading":
        assert 27.0 <= c.duration <= 33.0 and c.mechanics == "switching"
        assert (c.speed < -0.5).any() and (c.speed > 0.5).any()  # reverses and drives forward
        assert "fuel_check" in c.header


@pytest.fixture(scope="session")
def library_runs():
    """Every registered architecture on every built-in cycle: {(arch, cycle): (row, frame, raw)}.

    The cycles of one architecture run in one vmapped call (study.simulate_cases, on the union
    of the mechanics models): one compilation per architecture keeps this inside the CI budget.
    """
    from effcompare import cases as study
    from effcompare.architectures.registry import names, resolve_architecture

    cycles = [load_cycle(p) for p in builtin_cycles().values()]
    out = {}
    for name in names():
        arch, ps = resolve_architecture(name)
        cases = [study.Case(ps.name, arch, ps, c) for c in cycles]
        for case, res in zip(cases, study.simulate_cases(cases), strict=True):
            out[(name, case.cycle.name)] = res
    return out


# (architecture, cycle) -> fragment of the reason of a stated infeasibility (a real finding).
# dc_pump on lock_to_lock_rated: see KNOWN_INFEASIBLE above; electric on lock_to_lock_rated:
# 30 deg/s against the scrub torque draws about 10.3 kW from the 48 V bus, just over the 10 kW the
# alternator is rated for (the power limit the reference paper names). valve_hydrostatic on
# short_loading asks a few N m above the full-load curve for a moment at the lift phase: the
# governed engine (the default) carries it on its inertia with a droop well inside
# engine.droop_max, so it is ok (with the prescribed speed it is infeasible, tests/test_engine.py).
# valve_hydrostatic on standstill_ramps_20dps: the sharp-cornered 20 deg/s ramps from a hold on
# concrete drive its cylinder about 1.4 bar past the shock valves' 250 bar (the steering unit has no
# pressure cut-off; dc_pump's tuned controller holds 252 bar against its 274 bar reliefs).
KNOWN_PAIRS = {
    ("electric", "lock_to_lock_rated"): "limits.bus_power",
    ("valve_hydrostatic", "standstill_ramps_20dps"): "relief.cracking",
    ("dc_pump", "lock_to_lock_rated"): KNOWN_INFEASIBLE["lock_to_lock_rated"],
}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(builtin_cycles()))
@pytest.mark.parametrize("arch", ["dc_pump", "electric", "valve_hydrostatic"])
def test_every_builtin_cycle_runs_on_every_architecture(library_runs, arch, name):
    from effcompare.energy import CATEGORIES

    row, ts, _ = library_runs[(arch, name)]
    # the energy balance closes within 0.1 % of the shaft energy; no loss is negative
    assert abs(row["balance_residual_J"]) <= 0.001 * max(abs(row["shaft_energy_J"]), 1.0)
    for c in CATEGORIES:
        assert row[f"loss_{c}_J"] >= -1e-9 * abs(row["shaft_energy_J"]), c
    known = KNOWN_PAIRS.get((arch, name))
    if known and row["status"] != "ok":
        assert row["status"] == "infeasible"
        assert all(known in r for r in row["reason"].split("; ")), row["reason"]
    else:
        assert row["status"] == "ok", row["reason"]
    assert row["fuel_g"] > 0.0 and row["machine_fuel_g"] > row["fuel_g"]
    if not known:  # the governed engine stays within its droop limit (a torque excess is no failure there)
        from effcompare.architectures.registry import resolve_architecture

        droop_max = resolve_architecture(arch)[1].value("engine.droop_max")
        assert row["engine_droop_max_pct"] < 100.0 * droop_max
    assert ts.time_s.iloc[-1] == pytest.approx(row["duration_s"])


@pytest.mark.slow
@pytest.mark.parametrize("arch,name", [("dc_pump", "static_loading"), ("dc_pump", "lane_change_20kmh"),
                                       ("dc_pump", "short_loading"), ("electric", "static_loading"),
                                       ("electric", "lane_change_20kmh")])
def test_one_program_per_architecture_is_each_model_alone(library_runs, run_case, arch, name):
    """library_runs runs every cycle of an architecture in ONE program (mechanics/union.py: one_dof,
    three_dof and switching cycles side by side, each with its own output samples); each must be
    what its own mechanics model gives when the cycle runs alone (simulate_case): the same steps
    and rejections, energies to 1e-9, the same samples."""
    row_u, ts_u, raw_u = library_runs[(arch, name)]
    row_s, ts_s, raw_s = run_case(arch, name)
    assert raw_u["solver"]["steps"] == raw_s["solver"]["steps"]
    assert raw_u["solver"]["rejected"] == raw_s["solver"]["rejected"]
    for k, v in raw_s["integrals"].items():
        assert raw_u["integrals"][k] == pytest.approx(v, rel=1e-9, abs=1e-9 * abs(raw_s["integrals"]["shaft"])), k
    assert raw_u["final_state"].shape == raw_s["final_state"].shape
    assert list(ts_u.columns) == list(ts_s.columns) and len(ts_u) == len(ts_s)
    np.testing.assert_allclose(ts_u.time_s, ts_s.time_s, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ts_u.articulation_deg, ts_s.articulation_deg, rtol=0, atol=1e-6)
    assert row_u["status"] == row_s["status"]


@pytest.mark.slow
def test_short_loading_machine_fuel_is_plausible(library_runs):
    """Whole-machine litres per hour on short_loading against the public figure, scaled.

    Domain notes: a Komatsu WA380 burns 25-28 L/h V-loading. Scaled by rated power 55.4/142 kW
    (WA380 about 142 kW: an assumption) that is 9.8-10.9 L/h for this loader; the range below
    widens it by a third for the crude scaling (the cycle's `# fuel_check:` header says the same).
    """
    row, _, _ = library_runs[("dc_pump", "short_loading")]
    assert 6.5 <= row["machine_fuel_L_per_h"] <= 14.5
    # steering is a small share of it
    assert 0.0 < row["fuel_L_per_h"] < 0.1 * row["machine_fuel_L_per_h"]


@pytest.mark.slow
def test_weighted_mix_of_two_cycles(library_runs):
    from effcompare import cases as study

    a, _, _ = library_runs[("dc_pump", "short_loading")]
    b, _, _ = library_runs[("dc_pump", "lock_to_lock_idle")]
    w = study.parse_weights(
        ["short_loading=0.8", "lock_to_lock_idle=0.2"],
        {"short_loading": "short_loading", "lock_to_lock_idle": "lock_to_lock_idle"},
    )
    (mix,) = study.weighted_mix_rows([a, b], w)
    assert mix["cycle"] == study.MIX_CYCLE and mix["duration_s"] == 3600.0
    assert mix["machine_fuel_L_per_h"] == pytest.approx(
        0.8 * a["machine_fuel_L_per_h"] + 0.2 * b["machine_fuel_L_per_h"]
    )
    assert mix["fuel_L"] == pytest.approx(mix["fuel_L_per_h"], rel=1e-9)  # one working hour
    assert mix["shaft_energy_J"] == pytest.approx(
        0.8 * 3600 / a["duration_s"] * a["shaft_energy_J"] + 0.2 * 3600 / b["duration_s"] * b["shaft_energy_J"]
    )
    assert mix["weights"] == "short_loading=0.8;lock_to_lock_idle=0.2"


def test_weights_parse_like_size():
    from effcompare import cases as study
    from effcompare.errors import InputError

    names = {"a": "a", "b": "b", "path/c.csv": "c", "c": "c"}
    assert study.parse_weights(None, names) is None
    w = study.parse_weights(["a=3", "path/c.csv=1"], names)
    assert w == pytest.approx({"a": 3 / (3 + 1 / 3 + 1), "b": (1 / 3) / (3 + 1 / 3 + 1), "c": 1 / (3 + 1 / 3 + 1)})
    for bad, frag in (
        ("a", "CYCLE=SHARE"),
        ("d=1", "not one of the chosen cycles"),
        ("a=x", "not a number"),
        ("a=-1", ">= 0"),
    ):
        with pytest.raises(InputError, match=frag):
            study.parse_weights([bad], names)


def test_compare_rejects_a_bad_weight_before_running(capsys):
    from effcompare.cli import main

    rc = main(
        ["compare", "-a", "dc_pump", "-c", "static_loading", "-c", "short_loading", "--weight", "lane_change_20kmh=1"]
    )
    assert rc == 2
    err = capsys.readouterr().err
    assert "lane_change_20kmh" in err and "not one of the chosen cycles" in err and "Traceback" not in err
