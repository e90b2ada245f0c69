"""``size`` on every registered architecture: built-in files, presets and an entry-point plug-in.

Each is sized on a small grid of its declared sizing axes over one short ramp (12 deg/s to
-25 deg at standstill, one chunk: one compilation each) and the physics is checked on both
sides of a limit where it has two: a pump too small to follow the ramp, a charge pump too small
to hold the low side, a motor winding whose current or voltage runs out, a screw lead that
needs too much torque or too much speed. The plug-in declares a limit of its own in its own
files and nothing else is edited for it.
"""

import importlib
import json
import textwrap

import numpy as np
import pandas as pd
import pytest

from effcompare.architectures import registry
from effcompare.cli import main
from effcompare.paths import ARCHITECTURE_DIR


@pytest.fixture(scope="module")
def slow_ramp(ramp_slow):
    return ramp_slow


def _size(tmp_path, arch, cycle, grid, extra=()):
    out = tmp_path / "out"
    argv = ["size", "-a", arch, "-c", str(cycle), "--chunk", "64", "-o", str(out), *extra]
    for g in grid:
        argv += ["--grid", g]
    assert main(argv) == 0
    return out, pd.read_csv(out / "sweep.csv"), json.loads((out / "manifest.json").read_text())


def _row(sweep, **point):
    """The sweep row at a grid point (values in the contract's SI: displacements per rev)."""
    mask = np.ones(len(sweep), bool)
    for k, v in point.items():
        mask &= np.isclose(sweep[k.replace("__", ".")], v, rtol=1e-9)
    (i,) = np.nonzero(mask)[0]
    return sweep.iloc[i]


def _check(sweep, man, expected):
    """Each expected point: status and a fragment of the reason; the margin's sign and its limit
    agree with the status; the recommendation names the limit it is measured against."""
    for point, status, fragment in expected:
        r = _row(sweep, **point)
        assert r["status"] == status, (point, r["reason"])
        if status == "ok":
            assert r["margin"] > 0 and isinstance(r["limit"], str) and r["limit"], point
        else:
            assert fragment in r["reason"], (point, r["reason"])
            assert r["margin"] <= 0, point
    rec = man["sweep"]["recommended"]
    assert rec["limit"] and rec["margin_against"] and rec["margin"] > 0
    names = {lim["name"] for lim in man["sweep"]["limits"]}
    assert {"tracking", "engine_torque"} <= names


CC = 1e-6  # m^3/rev


@pytest.mark.slow
def test_valve_hydrostatic_gear_pump(tmp_path, slow_ramp):
    _, sweep, man = _size(tmp_path, "valve_hydrostatic", slow_ramp, ["gear_pump.displacement=5:14:2"])
    _check(sweep, man, [
        ({"gear_pump.displacement": 5 * CC}, "infeasible", "tracking error"),
        ({"gear_pump.displacement": 14 * CC}, "ok", ""),
    ])


@pytest.mark.slow
def test_valve_hydrostatic_ls_preset_ls_pump(tmp_path, slow_ramp):
    _, sweep, man = _size(tmp_path, str(ARCHITECTURE_DIR / "valve_hydrostatic_ls.toml"), slow_ramp,
                          ["ls_pump.displacement=5:14:2"])
    _check(sweep, man, [
        ({"ls_pump.displacement": 5 * CC}, "infeasible", "tracking error"),
        ({"ls_pump.displacement": 14 * CC}, "ok", ""),
    ])


@pytest.mark.slow
def test_dc_pump_pump_and_charge_pump(tmp_path, slow_ramp):
    # without the low-pressure accumulator, which carries a short ramp's differential flow alone
    _, sweep, man = _size(
        tmp_path,
        "dc_pump",
        slow_ramp,
        ["pump.displacement=6:14:2", "charge_pump.displacement=0.1:6:2"],
        ["--set", "low_pressure.accumulator_volume=0"],
    )
    _check(sweep, man, [
        ({"pump.displacement": 6 * CC, "charge_pump.displacement": 6 * CC}, "infeasible", "tracking error"),
        ({"pump.displacement": 14 * CC, "charge_pump.displacement": 0.1 * CC}, "infeasible", "low pressure fell"),
        ({"pump.displacement": 14 * CC, "charge_pump.displacement": 6 * CC}, "ok", ""),
    ])
    bounds = [b for b in man["sweep"]["axis_bounds"] if b["axis"] == "charge_pump.displacement"]
    (big,) = [b for b in bounds if np.isclose(b["fixed"]["pump.displacement"], 14 * CC)]
    assert big["value_si"] == pytest.approx(6 * CC)  # the smallest charge pump that holds the low side


# the winding and the lead: current ~ lead / k_t (torque for the force), voltage ~ k_t / lead
# (back-EMF at the speed): too low a ratio runs into the current limit, too high into the voltage
@pytest.mark.slow
@pytest.mark.parametrize("preset, kt_hi", [("electric", 0.8), ("electric_24v.toml", 0.4)])
def test_electric_motor_and_screw(tmp_path, slow_ramp, preset, kt_hi):
    arch = preset if preset == "electric" else str(ARCHITECTURE_DIR / preset)
    kt_mid = 0.5 * (0.04 + kt_hi)
    _, sweep, man = _size(tmp_path, arch, slow_ramp, [f"motor.torque_constant=0.04:{kt_hi}:3", "screw.lead=5:12.5:2"])
    lead_s, lead_l = 5e-3, 12.5e-3
    _check(sweep, man, [
        # the motor at the long lead: current limit / feasible / voltage limit
        ({"motor.torque_constant": 0.04, "screw.lead": lead_l}, "infeasible", "limits.motor_current"),
        ({"motor.torque_constant": kt_mid, "screw.lead": lead_l}, "ok", ""),
        ({"motor.torque_constant": kt_hi, "screw.lead": lead_l}, "infeasible", "bus.voltage"),
        # the screw with the weak winding: a short lead is feasible, a long one runs out of current
        ({"motor.torque_constant": 0.04, "screw.lead": lead_s}, "ok", ""),
        # the screw with the mid winding: a short lead runs out of voltage
        ({"motor.torque_constant": kt_mid, "screw.lead": lead_s}, "infeasible", "bus.voltage"),
    ])


@pytest.mark.slow
def test_plugin_declares_its_own_limit(tmp_path, slow_ramp, monkeypatch):
    """An entry-point architecture with a limit of its own (peak shaft power against a parameter of
    its own file), swept over that threshold: the threshold moves with each variant."""
    pkg = tmp_path / "effcompare_plugin_limits.py"
    pkg.write_text(textwrap.dedent(f'''
        from pathlib import Path
        from effcompare.architectures.electric import Electric
        from effcompare.limits import Limit, SizingAxis

        class CappedDrive(Electric):
            name = "capped_drive"
            description = "plug-in test: the electric drive with a shaft power cap"
            default_params = Path({str(tmp_path / "capped_drive.toml")!r})
            limits = Electric.limits + (
                Limit("shaft_power", "peak_shaft_power_W", ("limits.shaft_power",), "max",
                      quantity="peak shaft power", unit="kW", what="the belt drive's rating", shown=1e-3, digits=2),
            )
            sizing_axes = (SizingAxis("limits.shaft_power", 0.5, 2.0, 3),)
    '''))
    toml = (ARCHITECTURE_DIR / "electric.toml").read_text()
    toml = toml.replace('architecture = "electric"', 'architecture = "capped_drive"').replace(
        'name = "electric"', 'name = "capped_drive"'
    )
    toml = toml.replace(
        'include = ["vehicle_compact_loader.toml"]',
        f"include = [{str(ARCHITECTURE_DIR / 'vehicle_compact_loader.toml')!r}]",
    )
    toml = toml.replace(
        "[limits]\n", '[limits]\nshaft_power = { value = 6.0, unit = "kW", source = "test", positive = true }\n'
    )
    (tmp_path / "capped_drive.toml").write_text(toml)
    dist = tmp_path / "effcompare_plugin_limits-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: effcompare-plugin-limits\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(
        "[effcompare.architectures]\ncapped_drive = effcompare_plugin_limits:CappedDrive\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    importlib.invalidate_caches()
    monkeypatch.setattr(registry, "_ENTRY_POINTS_LOADED", False)
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.setattr(registry, "_DEFAULT_FILES", dict(registry._DEFAULT_FILES))
    # six thresholds: the batch of test_electric_motor_and_screw's 3 x 2 grid, whose compiled
    # program this one is (the plug-in's dynamics are Electric's, its own parameter unused in
    # the run, so jit's program and JAX's compilation cache entry are the same)
    _, sweep, man = _size(tmp_path, "capped_drive", slow_ramp, ["limits.shaft_power=0.5:50:6"])
    _check(sweep, man, [
        ({"limits.shaft_power": 500.0}, "infeasible", "the belt drive's rating 0.50 kW (limits.shaft_power)"),
        ({"limits.shaft_power": 50e3}, "ok", ""),
    ])
    assert "shaft_power" in {lim["name"] for lim in man["sweep"]["limits"]}
    assert _row(sweep, limits__shaft_power=500.0)["limit"] == "shaft_power"


def test_every_architecture_declares_sizing_axes_that_make_a_grid():
    """The default grid (``size`` without ``--grid``) parses for every registered architecture and
    preset; every declared limit's thresholds are parameters of its file."""
    from effcompare.architectures.registry import names, resolve_architecture
    from effcompare.limits import describe
    from effcompare.sizing import default_grid, parse_grid

    refs = [*names(), str(ARCHITECTURE_DIR / "valve_hydrostatic_ls.toml"), str(ARCHITECTURE_DIR / "electric_24v.toml")]
    for ref in refs:
        arch, ps = resolve_architecture(ref)
        items = default_grid(arch, ps)
        assert items, ref
        axes = parse_grid(items, ps)
        for ax in arch.sizing_axes:
            assert axes[ax.path].min() < ps.value(ax.path) < axes[ax.path].max()
        assert all("missing" not in d for d in describe(arch.all_limits, ps)), ref
    arch, ps = resolve_architecture(str(ARCHITECTURE_DIR / "valve_hydrostatic_ls.toml"))
    assert [a.path for a in arch.sizing_axes] == ["ls_pump.displacement"]


def test_limit_reason_margin_and_threshold_sum():
    """A relief that opens at its setting above the low side: the threshold is the sum of two
    paths, reaching it breaks the limit, the reason says by how much; the margin is the relative
    slack; a row without the metric leaves the limit out."""
    from effcompare.architectures.registry import resolve_architecture
    from effcompare.limits import batch_margins, check

    arch, ps = resolve_architecture("dc_pump")
    relief = (ps.value("relief.cracking") + ps.value("low_pressure.relief_cracking")) / 1e5
    low = ps.value("requirement.low_pressure_min") / 1e5
    ok = {"tracking_max_deg": 1.5, "min_low_pressure_bar": 40.0, "peak_pressure_bar": 0.4 * relief}
    reasons, margin, limit = check(arch.all_limits, ok, ps)
    assert reasons == [] and limit == "tracking" and margin == pytest.approx(0.5)
    bad = dict(ok, peak_pressure_bar=relief + 2.0)
    reasons, margin, limit = check(arch.all_limits, bad, ps)
    assert limit == "relief" and margin == pytest.approx(-2.0 / relief)
    assert (
        len(reasons) == 1
        and "relief.cracking + low_pressure.relief_cracking" in reasons[0]
        and "2.0 bar over" in reasons[0]
    )
    assert check(arch.all_limits, dict(ok, peak_pressure_bar=relief), ps)[0]  # reaching the opening pressure
    # vectorised: one row per variant, a swept threshold moves with its variant
    rows = pd.DataFrame([ok, bad, dict(ok, min_low_pressure_bar=float("nan"))])
    m, names = batch_margins(arch.all_limits, rows, ps, {"requirement.low_pressure_min": np.array([10e5, 15e5, 15e5])})
    col = names.index("low_pressure")
    np.testing.assert_allclose(m[:, col][:2], [3.0, 40.0 / low - 1.0], rtol=1e-12)
    assert np.isnan(m[2, col])
