"""electric: exact power closure, efficiency chain, standby, and the two presets on the cycles."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from effcompare.architectures.electric import CURRENT_SATURATED
from effcompare.energy import CATEGORIES
from effcompare.mechanics import Inputs
from effcompare.paths import ARCHITECTURE_DIR

PRESET_24V = str(ARCHITECTURE_DIR / "electric_24v.toml")
ELECTRIC_SIGNALS = ("loss_alternator_W", "loss_inverter_W", "loss_copper_W", "loss_iron_W", "brake_resistor_W")


def _inputs(cmd=0.0, rate=0.0, engine_speed=157.08):
    f = jnp.asarray
    return Inputs(f(0.0), f(cmd), f(rate), f(0.0), f(0.0), f(engine_speed), f(0.0), f(0.6))


@pytest.fixture(scope="module", params=["electric", PRESET_24V], ids=["48V", "24V"])
def preset(request):
    from effcompare.architectures.registry import resolve_architecture

    return resolve_architecture(request.param)


def _closure_check(arch, p):
    @jax.jit
    def check(x, phi, phid, inp):
        ev = arch.evaluate(x, phi, phid, inp, p)
        def stored(xx, ph):
            return arch.evaluate(xx, ph, phid, inp, p).stored_energy

        _, ds = jax.jvp(stored, (x, phi), (ev.dx, phid))
        losses = sum(ev.losses.values())
        scale = jnp.abs(ev.shaft_power) + jnp.abs(ev.actuator_power) + losses + jnp.abs(ds)
        parts = jnp.stack([ev.signals[k] for k in ELECTRIC_SIGNALS] + list(ev.losses.values()))
        p_nut = ev.signals["nut_velocity_m_s"] * ev.signals["actuator_force_N"]
        return ev.shaft_power - ev.actuator_power - losses - ds, scale, parts, p_nut

    return check


@pytest.mark.parametrize("geometry", ["constant_arm", "mounting_points"])
def test_power_closes_exactly_and_losses_nonnegative_in_all_quadrants(preset, geometry):
    from effcompare.architectures.registry import build

    _, ps = preset
    ps = ps.with_overrides({"joint.geometry": geometry})
    arch = build(ps)
    check = _closure_check(arch, ps.tree())
    rng = np.random.default_rng(7 if geometry == "constant_arm" else 11)
    k = ps.value("compliance.stiffness")
    seen = set()
    for n in range(48):
        # force sign x nut-speed sign: the four quadrants, plus states near zero speed and force
        sf, sv = ((1, 1), (1, -1), (-1, 1), (-1, -1))[n % 4]
        small = n % 3 == 0
        omega = sv * (rng.uniform(0, 2) if small else rng.uniform(20, 400))
        delta = sf * (rng.uniform(0, 2e3) if small else rng.uniform(5e3, 1.2e5)) / k
        phi, phid = rng.uniform(-0.6, 0.6), rng.uniform(-0.8, 0.8)
        inp = _inputs(rng.uniform(-0.6, 0.6), rng.uniform(-0.5, 0.5), rng.uniform(80, 280))
        resid, scale, parts, p_nut = check(jnp.asarray([omega, delta]), jnp.asarray(phi), jnp.asarray(phid), inp)
        # an identity of the model: only float64 rounding of terms up to ~1e5 W remains
        assert abs(float(resid)) <= 1e-9 * float(scale) + 1e-9
        assert np.all(np.asarray(parts) >= -1e-9 * float(scale)), np.asarray(parts)
        if not small:
            seen.add((np.sign(omega), np.sign(float(p_nut))))
    # the random states include driving and back-driven screws in both directions
    assert seen == {(1.0, 1.0), (1.0, -1.0), (-1.0, 1.0), (-1.0, -1.0)}


# ----------------------------------------------------------------- efficiency chain
def _steady_point(arch, p, force, omega, phi=0.1):
    """A steady state (rotor and compliance at rest relative to each other) at rod force
    ``force`` [N] and motor speed ``omega`` [rad/s]: the command is solved so that omega' = 0."""
    lm = float(p.screw.lead / p.gear.ratio)
    from effcompare.mechanics import actuator_kinematics

    _, dsdphi = actuator_kinematics(jnp.asarray(phi), arch.geometry, p)
    v_nut = lm * omega
    phid = v_nut / float(dsdphi)  # rod speed = nut speed: the compliance holds its deflection
    x = jnp.asarray([omega, force / float(p.compliance.stiffness)])

    @jax.jit
    def ev(cmd):
        return arch.evaluate(x, jnp.asarray(phi), jnp.asarray(phid), _inputs(cmd, phid), p)

    cmd = brentq(lambda c: float(ev(c).dx[0]), phi - 0.1, phi + 0.1, xtol=1e-15, rtol=1e-15)
    e = ev(cmd)
    assert abs(float(e.dx[1])) < 1e-12 and abs(float(e.dx[0])) < 1e-6
    return e, v_nut


def _hand_chain(p, force, omega, engine_speed=157.08):
    """The chain from the parameters alone: stage by stage from the rod back to the bus."""
    def g(path):
        return float(p[path])

    lead, ratio = g("screw.lead"), g("gear.ratio")
    p_rod = force * lead / ratio * omega
    driving = p_rod > 0
    if driving:
        eta_screw, eta_gear = g("screw.efficiency_forward"), g("gear.efficiency_forward")
        t_gear_in = force * lead / ratio / (eta_screw * eta_gear)
    else:
        eta_screw, eta_gear = g("screw.efficiency_back"), g("gear.efficiency_back")
        t_gear_in = force * lead / ratio * eta_screw * eta_gear
    sgn = math.copysign(1.0, omega)
    t_drag = (g("motor.iron_hysteresis_torque") + g("motor.friction_coulomb")) * sgn + (
        g("motor.iron_eddy_coefficient") + g("motor.friction_viscous")
    ) * omega
    i = (t_gear_in + t_drag) / g("motor.torque_constant")
    p_el = g("motor.torque_constant") * i * omega + g("motor.resistance") * i * i
    # the inverter's |i| is rounded over numerics.current_rounding: sqrt(i^2 + e^2) - e, which is
    # |i| - e to within e^2 / (2 |i|) (< 1e-4 A here)
    abs_i = abs(i) - g("numerics.current_rounding")
    p_dc = p_el + g("inverter.standby_power") + abs_i * (
        g("inverter.conduction_drop") + g("inverter.switching_factor") * g("bus.voltage")
    )
    no_load = g("alternator.no_load_torque") * g("alternator.speed_ratio") * engine_speed
    if driving:
        eta_motor = t_gear_in * omega / p_el
        eta_inverter = p_el / p_dc
        eta_alternator = p_dc / (no_load + p_dc / g("alternator.efficiency"))
        eta = eta_alternator * eta_inverter * eta_motor * eta_gear * eta_screw
    else:  # rod -> bus: what the bus receives per watt the load puts into the screw
        eta_motor = p_el / (t_gear_in * omega)
        eta_inverter = p_dc / p_el
        eta = eta_screw * eta_gear * eta_motor * eta_inverter
    return dict(eta=eta, i=i, p_dc=p_dc, no_load=no_load, eta_motor=eta_motor, eta_inverter=eta_inverter)


@pytest.mark.parametrize(
    "force, omega",
    [(45e3, 180.0), (-45e3, -180.0), (20e3, 60.0), (-45e3, 180.0), (45e3, -180.0), (30e3, -90.0)],
    ids=["drive+", "drive-", "drive-part-load", "back-driven+", "back-driven-", "back-driven-part-load"],
)
def test_chain_efficiency_is_the_product_of_its_parts(preset, force, omega):
    arch, ps = preset
    p = ps.tree()
    e, v_nut = _steady_point(arch, p, force, omega)
    hand = _hand_chain(p, force, omega)
    # what separates the model from the hand chain: the blends of sign(omega) (tanh over
    # 0.5 rad/s at >= 60 rad/s) and of the stages' efficiencies (tanh over 5 W at >= 0.4 kW) are
    # 1 to within 1e-50; the |i| rounding (hand chain above) leaves < 1e-4 A x 1 V: rtol 1e-6
    np.testing.assert_allclose(float(e.signals["motor_current_A"]), hand["i"], rtol=1e-6)
    p_rod = float(e.actuator_power)
    np.testing.assert_allclose(p_rod, force * v_nut, rtol=1e-12)
    if p_rod > 0:
        np.testing.assert_allclose(p_rod / float(e.shaft_power), hand["eta"], rtol=1e-6)
        if abs(force) >= 45e3:  # near the sizing point (motor above rated torque, 1700 rpm)
            # domain notes: motor 90-97 % near rated (less at peak torque), inverter 95-98 %
            # (the 24 V drive carries twice the current through the same conduction drop: 93.7 %)
            assert 0.80 < hand["eta_motor"] < 0.97 and 0.93 < hand["eta_inverter"] < 0.99
    else:
        p_bus = float(e.signals["bus_power_W"])
        np.testing.assert_allclose(p_bus / p_rod, hand["eta"], rtol=1e-6)
        # the regenerated power exceeds the standby: the alternator idles, the brake resistor
        # takes the rest, and the shaft pays the alternator's no-load drag alone
        assert p_bus < 0
        np.testing.assert_allclose(float(e.signals["brake_resistor_W"]), -p_bus, rtol=1e-9)
        np.testing.assert_allclose(float(e.shaft_power), hand["no_load"], rtol=1e-9)


# ----------------------------------------------------------------- standby
def test_zero_command_at_standstill_costs_the_standby_alone(preset):
    arch, ps = preset
    p = ps.tree()
    omega_e = 1500 * math.pi / 30
    ev = arch.evaluate(jnp.zeros(2), jnp.asarray(0.0), jnp.asarray(0.0), _inputs(0.0, 0.0, omega_e), p)
    # hand calculation: alternator drag + standby electronics through the alternator
    no_load = ps.value("alternator.no_load_torque") * ps.value("alternator.speed_ratio") * omega_e
    standby = ps.value("inverter.standby_power")
    expected = no_load + standby / ps.value("alternator.efficiency")
    assert 225.0 < expected < 235.0  # 196 W drag + 33 W for 20 W of electronics
    # rtol: the brake resistor's rounding, 1 W x log(1 + exp(-20)), is 2e-9 W
    np.testing.assert_allclose(float(ev.shaft_power), expected, rtol=1e-10)
    np.testing.assert_allclose(float(ev.losses["electric"]), expected, rtol=1e-10)
    assert float(ev.losses["mechanical"]) == 0.0 and float(ev.actuator_power) == 0.0
    np.testing.assert_array_equal(np.asarray(ev.dx), 0.0)
    assert float(ev.joint_torque) == 0.0


@pytest.fixture(scope="module")
def zero_cycle(tmp_path_factory):
    path = tmp_path_factory.mktemp("cycles") / "zero_standstill.csv"
    path.write_text(
        "# name: zero_standstill\n# source: test: no command at standstill\n# mechanics: one_dof\n"
        "time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm\n0,0,0,1500\n2,0,0,1500\n",
        encoding="utf-8",
    )
    return str(path)


def test_zero_demand_run_integrates_to_the_standby(run_case, zero_cycle):
    from effcompare.architectures.registry import resolve_architecture

    # at the cycle's engine speed: a governed engine droops a little under the standby torque, and
    # the alternator's drag follows its speed (test_governed_standby_follows_the_drooped_speed)
    row, ts, _ = run_case("electric", zero_cycle, engine__governor="prescribed")
    _, eps = resolve_architecture("electric")
    omega_e = 1500 * math.pi / 30
    standby_w = eps.value("alternator.no_load_torque") * eps.value("alternator.speed_ratio") * omega_e + eps.value(
        "inverter.standby_power"
    ) / eps.value("alternator.efficiency")
    assert row["status"] == "ok", row["reason"]
    np.testing.assert_allclose(row["shaft_energy_J"], standby_w * 2.0, rtol=1e-9)
    np.testing.assert_allclose(row["loss_electric_J"], standby_w * 2.0, rtol=1e-9)
    assert row["actuator_work_J"] == 0.0 and row["loss_mechanical_J"] == 0.0
    assert np.abs(ts.motor_current_A).max() == 0.0 and np.abs(ts.articulation_deg).max() == 0.0


def test_governed_standby_follows_the_drooped_speed(run_case, zero_cycle):
    """With the governed engine the standby torque droops the speed to its steady value, and the
    standby draw is the alternator's at that speed: below the prescribed-speed run's, within the
    droop (engine.governor_droop of the full-load torque at 1500 rpm)."""
    governed, ts, _ = run_case("electric", zero_cycle)
    prescribed, _, _ = run_case("electric", zero_cycle, engine__governor="prescribed")
    assert governed["status"] == "ok", governed["reason"]
    ratio = governed["shaft_energy_J"] / prescribed["shaft_energy_J"]
    droop = governed["engine_droop_max_pct"] / 100.0
    assert 0.0 < droop < 0.01 and 1.0 - 2.0 * droop < ratio < 1.0


# ----------------------------------------------------------------- presets on the cycles
@pytest.fixture(scope="module")
def static48(run_case):
    return run_case("electric", "static_loading")


@pytest.fixture(scope="module")
def lane48(run_case):
    return run_case("electric", "lane_change_20kmh")


@pytest.fixture(scope="module")
def static24(run_case):
    return run_case(PRESET_24V, "static_loading")


@pytest.mark.parametrize("which", ["static48", "lane48"])
def test_48v_meets_the_requirement_and_closes_the_balance(which, request):
    row, ts, out = request.getfixturevalue(which)
    from effcompare.architectures.registry import resolve_architecture

    _, ps = resolve_architecture("electric")
    assert row["status"] == "ok", row["reason"]
    assert abs(row["balance_residual_J"]) < 0.001 * row["shaft_energy_J"]
    assert row["tracking_max_deg"] < math.degrees(ps.value("requirement.tracking_max"))
    assert row["peak_motor_current_A"] < CURRENT_SATURATED * ps.value("limits.motor_current")
    assert row["peak_bus_power_W"] < ps.value("limits.bus_power")
    for c in CATEGORIES:
        assert row[f"loss_{c}_J"] >= 0, c
        assert ts[f"loss_{c}_W"].min() >= -1e-6, c
        if c not in ("electric", "mechanical"):
            assert row[f"loss_{c}_J"] == 0, c
    # the drive's voltage limit is not modelled: the back-EMF plus resistive drop must stay
    # inside the bus voltage with a modulation margin
    assert np.abs(out["series"]["motor_voltage_V"]).max() < 0.9 * ps.value("bus.voltage")
    for col in ("motor_current_A", "motor_speed_rpm", "bus_power_W"):
        assert col in ts.columns


def test_48v_static_loading_scrubs_at_the_expected_force(static48):
    row, ts, _ = static48
    ramp = np.abs(ts.articulation_rate_deg_s) > 18
    force = np.abs(ts.actuator_force_N[ramp])
    # sliding front tires: about 11.1 kN m scrub + 0.7 kN m joint and tire damping at 22 deg/s
    # over the 0.2 m arm, 59 kN; the breakaway peaks when a ramp reverses the wind-up
    assert 55e3 < np.median(force) < 65e3
    assert 55e3 < np.abs(ts.actuator_force_N).max() < 85e3
    # holding the wound-up tires costs current (a ball screw does not self-lock)
    hold = (ts.time_s > 3.0) & (ts.time_s < 3.6)
    assert np.abs(ts.motor_current_A[hold]).min() > 100.0
    assert row["loss_electric_J"] > row["loss_mechanical_J"] > 0


def test_24v_static_loading_is_infeasible_at_the_current_limit(static24):
    row, _, _ = static24
    assert abs(row["balance_residual_J"]) < 0.001 * row["shaft_energy_J"]
    assert row["status"] == "infeasible"
    assert "limits.motor_current" in row["reason"]
    assert row["peak_motor_current_A"] >= CURRENT_SATURATED * 400.0


def test_feasibility_names_the_bus_power_limit():
    from effcompare.architectures.registry import resolve_architecture

    arch, ps = resolve_architecture(PRESET_24V)
    ok = arch.feasibility({"tracking_max_deg": 1.0, "peak_motor_current_A": 100.0, "peak_bus_power_W": 3000.0}, ps)
    assert ok == []
    reasons = arch.feasibility({"tracking_max_deg": 1.0, "peak_motor_current_A": 100.0, "peak_bus_power_W": 5000.0}, ps)
    assert len(reasons) == 1 and "limits.bus_power" in reasons[0] and "5.00 kW" in reasons[0]
