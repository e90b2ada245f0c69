"""Engine fuel model: the map reproduces itself, marginal fuel follows its slope, torque limit."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from effcompare import engine as eng
from effcompare.errors import InputError
from effcompare.paths import ARCHITECTURE_DIR

RPM = math.pi / 30.0
DATA = ARCHITECTURE_DIR / "data"


@pytest.fixture(scope="module")
def paramset():
    from effcompare.architectures.registry import resolve_architecture

    return resolve_architecture("dc_pump")[1]


@pytest.fixture(scope="module")
def engine(paramset):
    e = eng.engine_model(paramset)
    assert e.model == "bsfc_map"  # the default
    return e


def test_default_files_are_what_the_generator_writes(tmp_path):
    m, f = eng.write_default_engine_files(tmp_path)
    assert m.read_text() == (DATA / m.name).read_text()
    assert f.read_text() == (DATA / f.name).read_text()
    assert "SYNTHETIC" in (DATA / m.name).read_text().splitlines()[1]


def test_map_reproduces_its_own_points(engine, paramset):
    """At every map point fuel rate = BSFC x P, exactly as the table says."""
    p = paramset.tree()
    m = engine.map
    fuel = jax.jit(lambda w, pw: engine.fuel_rate(w, pw, p))
    for i, w in enumerate(m.speed):
        for j, t in enumerate(m.torque[1:]):
            expected = m.bsfc[i, j] / 3.6e9 * t * w  # g/kWh x W -> kg/s
            got = float(fuel(jnp.asarray(w), jnp.asarray(t * w)))
            assert got == pytest.approx(expected, rel=1e-12), (w / RPM, t)


def test_map_matches_published_shape(engine):
    """Minimum BSFC 210-230 g/kWh inside the full-load curve; rated point; idle fuel."""
    m = engine.map
    fl = np.interp(m.speed, engine.full_load.speed, engine.full_load.torque)
    inside = m.torque[None, 1:] <= fl[:, None] + 1e-9
    bsfc = np.where(inside, m.bsfc, np.nan)
    assert 210.0 <= np.nanmin(bsfc) <= 230.0
    i = int(np.argmin(np.abs(m.speed / RPM - 2600)))
    assert float(np.interp(2600 * RPM, engine.full_load.speed, engine.full_load.torque)) * 2600 * RPM == pytest.approx(
        55.4e3, rel=1e-3
    )
    assert float(np.interp(1600 * RPM, engine.full_load.speed, engine.full_load.torque)) == pytest.approx(265.0)
    # no-load (friction + pumping) fuel at low idle: a fraction of a litre per hour, rising with speed
    idle_L_h = m.no_load_fuel()[0] * 3600 / 0.835
    assert 0.3 < idle_L_h < 1.5
    assert np.all(np.diff(m.no_load_fuel()) > 0)
    assert np.all(np.isfinite(m.bsfc[i]))


def test_constant_steering_load_costs_the_maps_slope(engine, paramset):
    """Within a map cell fuel is linear in torque: the steering fuel is slope x steering torque."""
    p = paramset.tree()
    m = engine.map
    i = int(np.argmin(np.abs(m.speed / RPM - 1800)))
    w = m.speed[i]
    j = int(np.searchsorted(m.torque, 100.0))  # cell [torque[j], torque[j+1]]
    t0, t1 = m.torque[j], m.torque[j + 1]
    slope = (m.fuel[i, j + 1] - m.fuel[i, j]) / (t1 - t0)  # kg/s per N m
    base = t0 + 0.2 * (t1 - t0)
    steer_torque = 0.5 * (t1 - t0)
    steer, machine = engine.steering_fuel_rates(jnp.asarray(w), jnp.asarray(base), jnp.asarray(steer_torque * w), p)
    assert float(steer) == pytest.approx(slope * steer_torque, rel=1e-10)
    # marginal BSFC of the cell (g/kWh) in the domain notes' Willans range, give or take
    marginal = slope / w * 3.6e9
    assert 175.0 < marginal < 215.0
    assert float(machine) == pytest.approx(m.fuel[i, j] + slope * (base + steer_torque - t0), rel=1e-10)
    # over a cycle: a constant steering power P for D seconds costs slope x (P / w) x D
    duration = 10.0
    assert float(steer) * duration == pytest.approx(slope * steer_torque * duration, rel=1e-10)


def test_bilinear_between_speeds_and_floor_below_zero(engine, paramset):
    p = paramset.tree()
    m = engine.map
    w = 0.5 * (m.speed[2] + m.speed[3])
    t = m.torque[5]
    got = float(engine.fuel_rate(jnp.asarray(w), jnp.asarray(t * w), p))
    assert got == pytest.approx(0.5 * (m.fuel[2, 5] + m.fuel[3, 5]), rel=1e-12)
    # the load drives the engine: fuel stays at the zero-torque (motoring/idle) floor
    floor = float(engine.fuel_rate(jnp.asarray(m.speed[0]), jnp.asarray(-20.0 * m.speed[0]), p))
    assert floor == pytest.approx(m.fuel[0, 0], rel=1e-12)
    # smooth enough for jit and grad: finite derivative across the floor and the cells
    g = jax.grad(lambda pw: engine.fuel_rate(jnp.asarray(m.speed[4]), pw, p))
    for pw in (-100.0, 0.0, 10.0, 3000.0, 25000.0):
        assert np.isfinite(float(g(jnp.asarray(pw))))
    # returned power (steering regenerates at zero base load) saves no fuel below the floor
    steer, _ = engine.steering_fuel_rates(jnp.asarray(m.speed[0]), jnp.asarray(0.0), jnp.asarray(-500.0), p)
    assert float(steer) <= 0.0 and abs(float(steer)) < 1e-6


def test_willans_choice(paramset):
    ps = paramset.with_overrides({"engine.model": "willans"})
    e = eng.engine_model(ps)
    assert e.model == "willans" and e.full_load is not None
    p = ps.tree()
    w = jnp.asarray(1500 * RPM)
    a = float(e.fuel_rate(w, jnp.asarray(10e3), p))
    b = float(eng.fuel_rate(w, jnp.asarray(10e3), p))
    assert a == b
    steer, _ = e.steering_fuel_rates(w, jnp.asarray(50.0), jnp.asarray(2e3), p)
    assert float(steer) == pytest.approx(2e3 / (0.42 * 43e6), rel=1e-3)
    with pytest.raises(InputError, match="engine.model"):
        paramset.with_overrides({"engine.model": "diesel"})


def test_overload_is_base_plus_steering_over_full_load(engine):
    w = jnp.asarray(2400 * RPM)
    fl = 226.0  # full-load curve at 2400 rpm
    assert float(engine.full_load_torque(w)) == pytest.approx(fl)
    over = float(engine.overload(w, jnp.asarray(200.0), jnp.asarray(40.0 * 2400 * RPM)))
    assert over == pytest.approx(200.0 + 40.0 - fl)


def test_summary_reports_engine_overload(dc_pump):
    """An overloaded run is infeasible, with the excess and its first time in the reason."""
    from effcompare import cases as study
    from effcompare.cycles import resolve_cycle
    from effcompare.energy import CATEGORIES

    arch, ps = dc_pump
    case = study.Case("dc_pump", arch, ps, resolve_cycle("static_loading"))
    integ = {"shaft": 1000.0, "actuator": 600.0, "fuel_steering": 1e-4, "fuel_machine": 2e-3, "tracking_sq": 0.0}
    integ.update({f"loss_{c}": 0.0 for c in CATEGORIES})
    integ["loss_pump_torque"] = 400.0
    ext = {
        k: 0.0 for k in ("tracking_max", "peak_pressure", "peak_shaft_power", "peak_motor_current", "peak_bus_power")
    }
    ext["min_low_pressure"] = -25e5
    out = {"integrals": integ, "extrema": dict(ext, engine_overload=-12.0, engine_overload_first=-np.inf),
           "stored_start": 0.0, "stored_end": 0.0, "finite": True, "duration": 10.0}
    row = study.summarize(case, out)
    assert row["status"] == "ok" and row["engine_overload_Nm"] == 0.0 and row["engine_torque_margin_Nm"] == 12.0
    assert row["machine_fuel_L_per_h"] == pytest.approx(2e-3 / 0.835 * 3600 / 10.0)
    out["extrema"] = dict(ext, engine_overload=7.5, engine_overload_first=-3.25)
    row = study.summarize(case, out)
    assert row["status"] == "infeasible"
    assert "engine" in row["reason"] and "7.5 N m" in row["reason"] and "t = 3.25 s" in row["reason"]
    assert row["engine_overload_Nm"] == 7.5


@pytest.mark.parametrize(
    "edit, fragment",
    [
        (lambda s: s.replace("800,10,", "800,0,", 1), "must be > 0"),
        (lambda s: "\n".join(ln for ln in s.splitlines() if not ln.startswith("1000,50,")), "is missing"),
        (lambda s: s.replace("bsfc_g_per_kWh", "bsfc"), "column 'bsfc_g_per_kWh' is missing"),
        (lambda s: s.replace("800,20,", "800,20,x", 1), "not a number"),
    ],
)
def test_bad_map_files(tmp_path, edit, fragment):
    f = tmp_path / "map.csv"
    f.write_text(edit((DATA / "engine_bsfc_map_55kw.csv").read_text()))
    with pytest.raises(InputError) as exc:
        eng.load_bsfc_map(f)
    assert fragment in str(exc.value) and str(f) in str(exc.value)


def _overloading(cycle):
    """``cycle`` with a base load ramped from 60 N m to 300 N m between 1 s and 2 s, at 1500 rpm."""
    import dataclasses

    base = np.interp(cycle.time, [0.0, 1.0, 2.0, 3.0], [60.0, 60.0, 300.0, 300.0])
    return dataclasses.replace(cycle, base_torque=base, engine_speed=np.full_like(cycle.time, 1500 * RPM))


@pytest.mark.slow
def test_overloading_cycle_is_reported_not_clipped(native):
    """Prescribed speed: a base load above the full-load curve makes the run infeasible, naming
    the excess and time.

    The same program as the prescribed run above (shapes of tests/test_logs.py's short cycle).
    """
    from effcompare import cases as study
    from effcompare.solver import SolverOptions

    case = study.resolve_case("dc_pump", _overloading(native), {"engine.governor": "prescribed"})
    row, _, _ = study.simulate_case(case, SolverOptions(record=False))
    full = 260.0  # full-load torque at 1500 rpm (between 255 at 1400 and 265 at 1600)
    assert row["status"] == "infeasible"
    assert row["engine_overload_Nm"] > 300.0 - full - 5.0
    assert row["engine_torque_margin_Nm"] == pytest.approx(-row["engine_overload_Nm"])
    assert "engine overloaded" in row["reason"]
    first = float(row["reason"].split("first at t = ")[1].split(" s")[0])
    assert 1.0 + (full - 60.0 - 25.0) / 240.0 <= first <= 1.0 + (full - 60.0) / 240.0 + 0.01
    # the fuel is not clipped at the full-load curve: the map is extrapolated and the run reported
    assert row["machine_fuel_g"] > 0.0


# ------------------------------------------------------------------------------ governed engine
def _settle(e, p, w_set, base, steer_torque, w0, t_end=2.0):
    """The governed engine's speed under a constant load from w0, integrated tightly (scipy Radau)."""
    from scipy.integrate import solve_ivp

    rate = jax.jit(lambda w: e.speed_derivative(w, jnp.asarray(w_set), jnp.asarray(base), steer_torque * w, p)[0])
    sol = solve_ivp(lambda t, y: [float(rate(jnp.asarray(y[0])))], (0.0, t_end), [w0], method="Radau",
                    rtol=1e-10, atol=1e-10, dense_output=True)
    return sol


def test_step_load_gives_the_droop_the_governor_parameters_imply(engine, paramset):
    """A steering torque step at the set point: the speed settles at omega_s (1 - delta T_s /
    T_fl(omega_s)) (base_load reference), with the time constant J delta omega_s / T_fl(omega_s);
    from no load with the no_load reference the base load droops it too; a load above the
    full-load curve lugs the speed down to where the curve meets the load."""
    p = paramset.tree()
    assert engine.governed and engine.reference == "base_load"  # the shipped defaults
    delta, inertia = paramset.value("engine.governor_droop"), paramset.value("engine.inertia")
    assert delta == pytest.approx(0.07) and inertia == pytest.approx(1.0)
    w_set, base, steer = 2000 * RPM, 100.0, 20.0
    full = float(engine.full_load_torque(jnp.asarray(w_set)))
    assert full == pytest.approx(256.0)
    sol = _settle(engine, p, w_set, base, steer, w_set)
    expected = w_set * (1.0 - delta * steer / full)
    assert sol.y[0, -1] == pytest.approx(expected, rel=1e-9)
    assert float(eng.steady_speed(engine, w_set, base, steer, p)) == pytest.approx(expected, rel=1e-12)
    tau = inertia * delta * w_set / full  # [s] 57 ms
    drop = (w_set - sol.sol(tau)[0]) / (w_set - expected)
    assert drop == pytest.approx(1.0 - math.exp(-1.0), abs=1e-6)

    # the steering's fuel: the machine's less that of the engine without steering (at the set point
    # under the base load, plus the torque of the set point's ramp): none without a steering load
    w_free, t_free = engine.free_operating_point(jnp.asarray(w_set), jnp.asarray(0.0), jnp.asarray(base), p)
    steer_fuel, machine = engine.governed_fuel_rates(jnp.asarray(w_set), jnp.asarray(base), w_free, t_free, p)
    assert float(steer_fuel) == 0.0 and float(machine) == pytest.approx(float(engine.map_fuel(w_set, base)))
    _, t_ramp = engine.free_operating_point(jnp.asarray(w_set), jnp.asarray(50.0), jnp.asarray(base), p)
    assert float(t_ramp) == pytest.approx(base + inertia * 50.0)
    steer_fuel, _ = engine.governed_fuel_rates(jnp.asarray(expected), jnp.asarray(base + steer), w_free, t_free, p)
    assert float(steer_fuel) == pytest.approx(
        float(engine.map_fuel(expected, base + steer)) - float(engine.map_fuel(w_set, base)), rel=1e-12
    )
    assert float(steer_fuel) > 0.0

    no_load = eng.Engine("bsfc_map", engine.map, engine.full_load, "governed", "no_load")
    sol = _settle(no_load, p, w_set, base, steer, w_set)
    assert sol.y[0, -1] == pytest.approx(w_set * (1.0 - delta * (base + steer) / full), rel=1e-9)
    assert float(no_load.initial_speed(w_set, base, p)) == pytest.approx(w_set * (1.0 - delta * base / full))

    # 200 + 40 N m at 2400 rpm, where the curve gives 226 N m: it lugs to 240 N m between
    # 2200 rpm (244 N m) and 2400 rpm (226 N m), at 2244.4 rpm; on the curve the speed settles with
    # J / (dT_fl/domega) = 1.2 s (30 s: e^-26)
    sol = _settle(engine, p, 2400 * RPM, 200.0, 40.0, 2400 * RPM, t_end=30.0)
    assert sol.y[0, -1] / RPM == pytest.approx(2200.0 + 4.0 / 18.0 * 200.0, abs=0.1)


def test_governed_engine_bad_choices(paramset):
    with pytest.raises(InputError, match="engine.governor"):
        paramset.with_overrides({"engine.governor": "isochronous"})
    with pytest.raises(InputError, match="engine.full_load"):
        eng.Engine("willans", None, None, "governed")


@pytest.fixture(scope="module")
def native(tmp_path_factory):
    """tests/test_logs.py's short travelling cycle (its arrays' shapes: one program with that file's runs)."""
    from effcompare.cycles import load_cycle
    from tests.test_logs import native_cycle

    path = tmp_path_factory.mktemp("native") / "c.csv"
    native_cycle(path)
    return load_cycle(path)


def test_governed_run_closes_the_engine_energy_balance(dc_pump, native):
    """brake work = base-load work + steering shaft energy + kinetic energy change, to the
    integration error; the steering balance as always; the kinetic energy change is J (w_end^2 -
    w_0^2) / 2 of the engine's speed state; the speed never rises above the set point under load."""
    from effcompare import cases as study
    from effcompare.solver import SolverOptions

    arch, ps = dc_pump
    row, _, out = study.simulate_case(study.Case("dc_pump", arch, ps, native), SolverOptions(record=False))
    assert row["status"] == "ok", row["reason"]
    brake = row["engine_brake_energy_J"]
    assert brake > row["engine_base_work_J"] > 0.0
    assert abs(row["engine_balance_residual_J"]) <= 1e-5 * brake
    assert abs(row["balance_residual_rel"]) <= 1e-4
    w0, w_end = 1500.0 * RPM, float(out["engine_speed_end"])  # base_load reference: starts at the set point
    expected_kinetic = 0.5 * ps.value("engine.inertia") * (w_end**2 - w0**2)
    assert row["engine_kinetic_energy_change_J"] == pytest.approx(expected_kinetic, rel=1e-9)
    assert w_end < 1700.0 * RPM and w_end > 0.97 * 1700.0 * RPM  # the ramp's end, drooped a little
    assert 0.0 < row["engine_droop_max_pct"] < 3.0 and row["engine_speed_min_rpm"] <= 1500.0
    from effcompare.mechanics import MODELS

    assert out["final_state"].shape == (len(arch.state_names) + len(MODELS[native.mechanics].state_names),)


def test_prescribed_speed_reproduces_the_model_without_an_engine_state(native):
    """engine.governor = prescribed is the speed-given model: no engine state, the cycle's speed,
    and that model's numbers on this cycle to the last digit (recorded with the vehicle's
    acceleration as the speed's 20 ms rate, solver.table_rate). electric: its controller is the
    one the numbers were first recorded with (dc_pump's default controller has changed since)."""
    from effcompare import cases as study
    from effcompare.solver import SolverOptions

    case = study.resolve_case("electric", native, {"engine.governor": "prescribed"})
    row, _, out = study.simulate_case(case, SolverOptions(record=False))
    assert "engine_brake" not in out["integrals"] and "engine_speed_end" not in out
    assert math.isnan(row["engine_droop_max_pct"]) and row["engine_speed_min_rpm"] == pytest.approx(1500.0)
    reference = {
        "shaft_energy_J": 796.5300990005682,
        "actuator_work_J": 3.3675203628781074,
        "loss_electric_J": 783.0863304953093,
        "fuel_g": 0.04116153729570358,
        "machine_fuel_g": 2.902962854120279,
        "tracking_max_deg": 0.05979487931676798,
    }
    for k, v in reference.items():
        assert row[k] == pytest.approx(v, rel=1e-12), k
    assert row["solver_steps"] == 517


def test_savings_against_the_baseline():
    """Per cycle: 100 (baseline - row) / baseline; the baseline saves 0; failed runs and a missing
    baseline give none; the default baseline is valve_hydrostatic when compared."""
    from effcompare import cases as study

    def row(arch, cycle, shaft, fuel, machine, status="ok"):
        return {"architecture": arch, "cycle": cycle, "variant": 0, "status": status, "shaft_energy_J": shaft,
                "fuel_g": fuel, "machine_fuel_g": machine}

    rows = [row("valve_hydrostatic", "a", 100.0, 2.0, 50.0), row("dc_pump", "a", 40.0, 1.5, 49.5),
            row("electric", "a", 120.0, 2.5, 50.5), row("dc_pump", "b", 10.0, 1.0, 9.0),
            row("valve_hydrostatic", "c", 10.0, 1.0, 9.0, "failed"), row("dc_pump", "c", 5.0, 0.5, 8.0)]
    assert study.resolve_baseline(None, [r["architecture"] for r in rows]) == "valve_hydrostatic"
    assert study.resolve_baseline(None, ["dc_pump", "electric"]) is None
    assert study.resolve_baseline("none", ["dc_pump"]) is None
    with pytest.raises(InputError, match="--baseline 'electric'"):
        study.resolve_baseline("electric", ["dc_pump"])
    study.add_savings(rows, "valve_hydrostatic")
    vh, dc, el, dc_b, _, dc_c = rows
    assert vh["shaft_energy_saving_pct"] == 0.0
    assert dc["shaft_energy_saving_pct"] == pytest.approx(60.0) and dc["fuel_saving_pct"] == pytest.approx(25.0)
    assert dc["machine_fuel_saving_pct"] == pytest.approx(1.0) and el["fuel_saving_pct"] == pytest.approx(-25.0)
    assert math.isnan(dc_b["fuel_saving_pct"]) and dc_b["saving_baseline"] == ""  # no baseline on cycle b
    assert math.isnan(dc_c["shaft_energy_saving_pct"]) and dc_c["saving_baseline"] == "valve_hydrostatic"
    study.add_savings(rows, None)
    assert all(math.isnan(r["fuel_saving_pct"]) and r["saving_baseline"] == "" for r in rows)


@pytest.mark.slow
def test_governed_engine_lugs_down_under_an_overload_and_the_droop_limit_says_when(dc_pump, native):
    """Governed: the same overload slows the engine instead; the run is infeasible by the droop
    limit (how far, first when), after the load first passed the full-load curve. The engine
    balance still closes (the stall below 100 rpm is booked)."""
    from effcompare import cases as study
    from effcompare.solver import SolverOptions

    arch, ps = dc_pump
    row, _, _ = study.simulate_case(study.Case("dc_pump", arch, ps, _overloading(native)), SolverOptions(record=False))
    assert row["status"] == "infeasible", row["reason"]
    assert "engine speed droop" in row["reason"] and "engine.droop_max" in row["reason"]
    first = float(row["reason"].split("first at t = ")[1].split(" s")[0])
    full = 260.0  # full-load torque at 1500 rpm
    assert 1.0 + (full - 60.0 - 25.0) / 240.0 <= first <= 3.0
    assert row["engine_droop_max_pct"] > 10.0 and row["engine_overload_Nm"] > 0.0
    assert abs(row["engine_balance_residual_J"]) <= 1e-4 * row["engine_brake_energy_J"]
