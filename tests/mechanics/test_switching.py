"""Cycles that stop and start: the blended mechanics is continuous and is the 1-DOF model at rest."""

import dataclasses

import numpy as np
import pytest

from effcompare import cases as study
from effcompare.cycles import load_cycle
from effcompare.mechanics.switching import travel_weight
from effcompare.solver import SolverOptions

CYCLE = """# name: stop_start
# source: test: articulate at a standstill, drive off while articulating, stop
time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm
0,0,0,1500
0.5,0,0,1500
1.6,10,0,1500
2.0,10,0,1500
3.5,10,8,1500
4.5,0,8,1500
5.5,0,8,1500
6.5,0,0,1500
7.0,0,0,1500
"""


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("sw")
    f = d / "stop_start.csv"
    f.write_text(CYCLE)
    cyc = load_cycle(f)
    assert cyc.mechanics == "switching"
    case = study.resolve_case("dc_pump", str(f))
    # the fixed step: both runs then take the same steps, so the models can be compared to
    # rounding (the adaptive control would weigh the switching model's extra states)
    fixed = SolverOptions(method="fixed")
    row, ts, _ = study.simulate_case(case, fixed)
    # the standstill prefix alone, on the 1-DOF model
    keep = cyc.time <= 2.0
    prefix = dataclasses.replace(
        cyc, mechanics="one_dof", time=cyc.time[keep], articulation_cmd=cyc.articulation_cmd[keep],
        speed=cyc.speed[keep], engine_speed=cyc.engine_speed[keep], base_torque=cyc.base_torque[keep],
        tire_friction=cyc.tire_friction[keep],
    )
    case1 = study.Case(case.arch_label, case.arch, case.paramset, prefix)
    row1, ts1, _ = study.simulate_case(case1, fixed)
    return row, ts, row1, ts1


def test_weight_band():
    assert float(travel_weight(0.0)) == 0.0 and float(travel_weight(0.29)) == 0.0
    assert float(travel_weight(0.81)) == 1.0 and float(travel_weight(-5.0)) == 1.0


def test_standstill_stretch_is_the_one_dof_model(runs):
    _, ts, _, ts1 = runs
    n = len(ts1)
    np.testing.assert_allclose(ts.articulation_deg[:n], ts1.articulation_deg, atol=1e-9)
    np.testing.assert_allclose(ts.p_B_bar[:n], ts1.p_B_bar, rtol=1e-9)


def test_start_and_stop_are_continuous_and_balanced(runs):
    row, ts, _, _ = runs
    assert row["status"] == "ok", row["reason"]
    dt = np.diff(ts.time_s)
    # no jumps: the articulation rate stays within what the pump can deliver, the force stays bounded
    assert np.abs(np.diff(ts.articulation_deg) / dt).max() < 40.0
    assert np.abs(ts.actuator_force_N).max() < 120e3
    # after the stop (v, r relax to the standstill kinematics) and while rolling the tire model acts
    rolling = ts.speed_kmh > 5
    assert np.abs(ts.tire_force_front_N[rolling]).max() > 100
    stopped = ts.time_s > 6.8
    np.testing.assert_allclose(ts.yaw_rate_deg_s[stopped], ts.articulation_rate_deg_s[stopped], atol=0.5)
