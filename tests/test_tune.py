"""effcompare tune: the gradient against a finite difference of the objective, the objective not
worse after than before, a tuned.toml that loads and runs, bad input exit 2.

Lean: one 1.2 s cycle, one gain (dc_pump control.gain), three L-BFGS-B iterations; the one
tuning is shared by the tests (a module fixture)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from effcompare.cli import main


@pytest.fixture(scope="module")
def step_cycle(profile_cycle):
    # a step of the command to -10 deg at 15 deg/s (corners rounded at 40 deg/s^2) and a hold
    return profile_cycle("step_right", "test: a step of the articulation command to the right and a hold",
                         [(0, 0.1), (-10, 0.5)], 15.0, 40.0)


@pytest.fixture(scope="module")
def tuned(step_cycle, tmp_path_factory):
    import effcompare as ec

    # the hand-set proportional controller (control.schedule = "fixed"), whose gain is control.gain
    t = ec.tune("dc_pump", [step_cycle], overrides={"control.schedule": "fixed"}, parameters=["control.gain"],
                maxiter=3)
    out = t.write(tmp_path_factory.mktemp("tune") / "dc")
    return t, out


def test_gradient_agrees_with_a_finite_difference_of_the_objective(tuned):
    t, _ = tuned
    x0 = np.asarray(t._start, dtype=float)
    v, g = t._evaluate(x0)
    h = 1e-3  # x is normalised by the start value: a 0.1 % step
    fd = (t._evaluate(x0 + h)[0] - t._evaluate(x0 - h)[0]) / (2 * h)
    assert math.isfinite(v) and g.shape == (1,)
    print(f"gradient {g[0]:.6g}, central difference {fd:.6g}")
    # the fixed-step run is smooth in the gain (rounded kinks): the central difference's own
    # error is O(h^2) of the curvature
    assert g[0] == pytest.approx(fd, rel=2e-2, abs=1e-4 * abs(v))


def test_objective_after_is_not_worse_than_before(tuned):
    t, _ = tuned
    obj = t.objective.set_index(["solver", "term"])
    fixed_before, fixed_after = obj.loc[("fixed", "objective"), ["before", "after"]]
    assert fixed_after <= fixed_before
    # the start is the normalisation: the weighted terms there are the weights (and the penalty)
    assert obj.loc[("fixed", "tracking"), "before"] == pytest.approx(1.0)
    assert obj.loc[("fixed", "energy"), "before"] == pytest.approx(1.0)
    assert list(t.parameters.columns) == ["parameter", "start", "tuned", "unit"]
    row = t.parameters.iloc[0]
    assert row["parameter"] == "control.gain" and row["unit"] == "1/deg" and row["start"] == pytest.approx(0.08)
    assert t.paramset.params["control.gain"].value == pytest.approx(row["tuned"])


def test_written_folder_and_tuned_toml_loads_and_runs(tuned, step_cycle, tmp_path, capsys):
    from effcompare.params import load_param_file

    t, out = tuned
    for name in ("tuned.toml", "tune.csv", "objective.csv", "runs.csv", "report.md", "manifest.json",
                 "responses_step_right.png"):
        assert (out / name).is_file(), name
    assert list(pd.read_csv(out / "objective.csv").columns[:3]) == ["term", "before", "after"]
    ps = load_param_file(out / "tuned.toml")
    p = ps.params["control.gain"]
    assert p.value == pytest.approx(float(t.parameters.iloc[0]["tuned"]), rel=1e-12)
    assert p.source.startswith("tuned by effcompare tune on step_right, objective ")
    assert "from 0.08 1/deg" in p.source
    # the gains not tuned keep their file's sources
    assert not ps.params["control.feedforward"].source.startswith("tuned")
    rc = main(["simulate", "-a", str(out / "tuned.toml"), "-c", str(step_cycle), "-o", str(tmp_path / "sim")])
    assert rc == 0
    summary = pd.read_csv(tmp_path / "sim" / "summary.csv")
    after = t.runs[t.runs.gains == "tuned"].iloc[0]
    assert summary.loc[0, "shaft_energy_J"] == pytest.approx(after["shaft_energy_J"], rel=1e-9)
    capsys.readouterr()


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--param", "pump.displacement"], "not a tunable parameter"),
        (["--weight-energy", "-1"], "--weight-energy"),
        (["--weight-tracking", "0", "--weight-overshoot", "0", "--weight-energy", "0"], "all 0"),
        (["--maxiter", "0"], "--maxiter"),
        (["--span", "1"], "--span"),
    ],
)
def test_bad_input_exits_2(extra, message, step_cycle, tmp_path, capsys):
    rc = main(["tune", "-a", "dc_pump", "-c", str(step_cycle), "-o", str(tmp_path / "t"), *extra])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert message in err and err.count("\n") == 1
    assert not (tmp_path / "t").exists()


def test_unknown_cycle_exits_2(tmp_path, capsys):
    rc = main(["tune", "-a", "dc_pump", "-c", "no_such_cycle", "-o", str(tmp_path / "t")])
    assert rc == 2
    assert "no_such_cycle" in capsys.readouterr().err


def test_command_direction_follows_the_last_move():
    from types import SimpleNamespace

    from effcompare.tuning import command_direction, overshoot_ms

    cyc = SimpleNamespace(time=np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0]),
                          articulation_cmd=np.array([0.0, 0.0, 0.2, 0.2, -0.1, -0.1]))
    t = np.array([0.5, 1.5, 2.5, 3.5, 4.5, 5.0])
    np.testing.assert_array_equal(command_direction(cyc, t), [0.0, 1.0, 1.0, -1.0, -1.0, -1.0])
    d = command_direction(cyc, t)
    # past the command in the direction it moved counts (samples 2, 3, 4); lagging behind it does
    # not (1, 5), nor anything before the first move (0)
    phi = np.array([0.1, 0.05, 0.25, 0.0, -0.15, -0.05])
    cmd = np.array([0.0, 0.1, 0.2, 0.05, -0.1, -0.1])
    assert overshoot_ms(d, phi, cmd) == pytest.approx(3 * 0.05**2 / 6)


def test_array_parameters_are_tuned_elementwise():
    """A gain table (an array-valued parameter) becomes one variable per element and is rebuilt whole."""
    import dataclasses

    from effcompare.architectures.registry import resolve_architecture
    from effcompare.tuning import _assemble, _bounds, _elements

    _, ps = resolve_architecture("dc_pump")
    table = np.array([0.06, 0.08, 0.1]) * 180 / np.pi
    params = dict(ps.params)
    params["control.gain"] = dataclasses.replace(params["control.gain"], value_si=table)
    ps = dataclasses.replace(ps, params=params)
    elems, x0 = _elements(ps, ["control.gain", "control.feedforward"])
    assert [e.label for e in elems] == ["control.gain[0]", "control.gain[1]", "control.gain[2]",
                                        "control.feedforward"]
    np.testing.assert_allclose(x0[:3], table)
    values = _assemble(ps, elems, np.array([1.0, 2.0, 3.0, 0.5]))
    np.testing.assert_allclose(np.asarray(values["control.gain"]), [1.0, 2.0, 3.0])
    assert float(values["control.feedforward"]) == 0.5
    b = _bounds(ps, elems, x0, 4.0)
    assert b[3] == (0.25, 1.0)  # feedforward: declared max 1 within the trust range
    assert b[0][0] == pytest.approx(table[0] / 4) and b[0][1] == pytest.approx(table[0] * 4)
