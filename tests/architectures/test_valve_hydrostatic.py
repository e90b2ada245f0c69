"""valve_hydrostatic (gear pump and load-sensing pump): power flows at an instant and on cycles.

At an instant: exact power closure, no negative loss, throttling equal to sum Q*dp over the
orifices (from the flows the model exposes), orifice laws as stated. On cycles: the pump
pressure follows the LS pressure plus the margin while steering, a zero-command standstill costs
the standby power a hand calculation from the parameters gives, static_loading closes its
balance within 0.5 % and tracks within the requirement.
"""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from effcompare.architectures.registry import build, resolve_architecture
from effcompare.components.valves import gear_pump
from effcompare.energy import BALANCE_TOLERANCE, CATEGORIES
from effcompare.mechanics import Inputs
from effcompare.paths import ARCHITECTURE_DIR

BAR = 1e5
ARCHS = {"gear": "valve_hydrostatic", "load_sensing": str(ARCHITECTURE_DIR / "valve_hydrostatic_ls.toml")}


def _inputs(rng):
    return Inputs(
        jnp.asarray(0.0), jnp.asarray(rng.uniform(-0.5, 0.5)), jnp.asarray(rng.uniform(-0.5, 0.5)),
        jnp.asarray(0.0), jnp.asarray(0.0), jnp.asarray(rng.uniform(80, 280)), jnp.asarray(0.0),
        jnp.asarray(0.6),
    )  # fmt: skip


def _states(arch, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        x = [rng.uniform(-1.0, 260.0) * BAR for _ in range(6)]
        x += [math.radians(rng.uniform(-15.0, 15.0)), rng.uniform(0.0, 1.0)]
        if arch.pump_type == "load_sensing":
            x.append(rng.uniform(0.0, 1.0))
        phi, phid = jnp.asarray(rng.uniform(-0.6, 0.6)), jnp.asarray(rng.uniform(-0.8, 0.8))
        out.append((jnp.asarray(x), phi, phid, _inputs(rng)))
    return out


@pytest.fixture(scope="module", params=list(ARCHS))
def model(request):
    arch, ps = resolve_architecture(ARCHS[request.param])
    assert arch.pump_type == request.param
    return arch, ps


PAIR_LINKAGE = {"cylinder.arrangement": "cross_connected_pair", "joint.geometry": "mounting_points"}


@pytest.mark.parametrize("variant", [{}, PAIR_LINKAGE])
def test_power_closes_exactly_and_losses_nonnegative(model, variant):
    _, ps = model
    ps = ps.with_overrides(variant)
    arch = build(ps)
    p = ps.tree()

    @jax.jit
    def check(x, phi, phid, inp):
        ev = arch.evaluate(x, phi, phid, inp, p)
        stored = lambda xx, ph: arch.evaluate(xx, ph, phid, inp, p).stored_energy  # noqa: E731
        _, ds = jax.jvp(stored, (x, phi), (ev.dx, phid))
        losses = sum(ev.losses.values())
        scale = jnp.abs(ev.shaft_power) + jnp.abs(ev.actuator_power) + losses + jnp.abs(ds)
        return ev.shaft_power - ev.actuator_power - losses - ds, scale, jnp.stack([ev.losses[c] for c in CATEGORIES])

    for x, phi, phid, inp in _states(arch, 40, seed=7 + len(variant)):
        resid, scale, losses = check(x, phi, phid, inp)
        # an identity of the model: only float64 rounding of terms up to ~1e5 W remains
        assert abs(float(resid)) <= 1e-9 * float(scale) + 1e-9
        assert np.all(np.asarray(losses) >= -1e-9 * float(scale))


@functools.cache
def _evaluate(arch):
    """Jitted ``arch.evaluate`` (one compile per architecture: state, inputs and parameters are
    arguments, shared by the tests of one model)."""
    return jax.jit(arch.evaluate)


def _line_resistance(length, diameter, p):
    # Hagen-Poiseuille, written out here rather than taken from the model
    mu = p.fluid.kinematic_viscosity * p.fluid.density
    return float(8.0 * mu * length / (math.pi * (diameter / 2.0) ** 4))


def test_throttling_is_sum_of_flow_times_pressure_drop(model):
    """Throttling, line and relief losses rebuilt from the exposed flows and the node pressures."""
    arch, ps = model
    p = ps.tree()
    ev_fn = _evaluate(arch)
    ln = p.lines
    r_sup = _line_resistance(ln.supply_length, ln.supply_diameter, p)
    r_cyl = _line_resistance(ln.length, ln.diameter, p)
    r_ret = r_cyl + _line_resistance(ln.return_length, ln.return_diameter, p)
    p_byp = float(p.excess_flow.bypass_pressure)
    for x, phi, phid, inp in _states(arch, 20, seed=11):
        ev = ev_fn(x, phi, phid, inp, p)
        q = {k[2:-5]: float(v) for k, v in ev.signals.items() if k.startswith("q_") and k.endswith("_m3_s")}
        pP, pCF, pM, pLS, pA, pB = (float(v) for v in x[:6])
        # (flow, pressure drop across the orifice alone): hoses take R*Q of the drop
        orifices = [
            (q["cf"], pP - pCF),  # priority valve CF edge
            (q["ef"], pP),  # EF edge (p_P - p_bypass) plus the excess flow over the bypass pressure
            (q["pilot"], pCF - pLS),
            (q["inlet"], pCF - pM - r_sup * q["inlet"]),
            (q["port_B"], pM - pB - r_cyl * q["port_B"]),
            (q["port_A"], pM - pA - r_cyl * q["port_A"]),
            (q["return_A"], pA - r_ret * q["return_A"]),
            (q["return_B"], pB - r_ret * q["return_B"]),
            (q["ls"], pM - pLS),
            (q["ls_drain"], pLS),
            (q["spool_leak"], pM),
            (q["piston_leak"], pA - pB),
            (q["anticav_A"], -pA),  # from tank (0 bar) into the chamber
            (q["anticav_B"], -pB),
            (q["cav_P"], -pP),
            (q["cav_CF"], -pCF),
            (q["cav_M"], -pM),
            (q["cav_LS"], -pLS),
        ]
        expected = sum(qq * dp for qq, dp in orifices)
        assert float(ev.losses["throttling"]) == pytest.approx(expected, rel=1e-9, abs=1e-6)
        line = (
            r_sup * q["inlet"] ** 2
            + r_cyl * (q["port_A"] ** 2 + q["port_B"] ** 2)
            + r_ret * (q["return_A"] ** 2 + q["return_B"] ** 2)
        )
        assert float(ev.losses["line"]) == pytest.approx(line, rel=1e-9, abs=1e-9)
        relief = q["ls_relief"] * pLS + q["relief_A"] * pA + q["relief_B"] * pB + q["pump_relief"] * pP
        assert float(ev.losses["relief"]) == pytest.approx(relief, rel=1e-9, abs=1e-9)
        # every orifice passes its flow down its pressure drop; the smooth make-up laws and the
        # EF neutral check pass micro-flows near their closed corners: allow 10 mW against them
        assert all(qq * dp >= -1e-2 for qq, dp in orifices)
        # the split of the EF loss the model reports as signals
        assert float(ev.signals["bypass_loss_W"]) == pytest.approx(q["ef"] * p_byp, rel=1e-12, abs=1e-12)
        assert float(ev.signals["priority_ef_loss_W"]) == pytest.approx(q["ef"] * (pP - p_byp), rel=1e-12, abs=1e-12)


def test_metering_flows_follow_the_orifice_law(model):
    """Inlet edge at 7 deg (mid-range): dp = rho Q^2 / (2 (Cd A)^2) + R_supply Q, A linear in theta."""
    arch, ps = model
    p = ps.tree()
    su = p.steering_unit
    theta = math.radians(7.0)
    x = [160 * BAR, 150 * BAR, 140 * BAR, 139 * BAR, 5 * BAR, 135 * BAR, theta, 0.2]
    if arch.pump_type == "load_sensing":
        x.append(0.8)
    ev = _evaluate(arch)(jnp.asarray(x), jnp.asarray(0.1), jnp.asarray(0.2), _inputs(np.random.default_rng(0)), p)
    q = float(ev.signals["q_inlet_m3_s"])
    area = float(su.inlet_area) * (theta - float(su.inlet_open)) / (float(su.inlet_full) - float(su.inlet_open))
    cd, rho = float(su.discharge_coefficient), float(p.fluid.density)
    r_sup = _line_resistance(p.lines.supply_length, p.lines.supply_diameter, p)
    dp = rho * q * q / (2.0 * (cd * area) ** 2) + r_sup * q
    # rounding of the law near dp = 0 (0.1 bar) and of the edge's corners: < 1e-4 here
    assert dp == pytest.approx(10 * BAR, rel=1e-3)
    # left deflection feeds the rod side B and drains A; the right-hand edges stay shut
    assert float(ev.signals["q_port_B_m3_s"]) > 0 and float(ev.signals["q_return_A_m3_s"]) > 0
    assert abs(float(ev.signals["q_port_A_m3_s"])) < 1e-4 * q and abs(float(ev.signals["q_return_B_m3_s"])) < 1e-4 * q


def test_gear_pump_efficiencies_at_rated_point():
    """The Wilson coefficients give the documented efficiencies at 200 bar, 1500 rpm."""
    _, ps = resolve_architecture("valve_hydrostatic")
    p = ps.tree()
    gp = p.gear_pump
    omega = 1500 * math.pi / 30
    q, torque, _, _ = gear_pump(
        jnp.asarray(200 * BAR), 0.0, omega, displacement=gp.displacement, slip=gp.slip_coefficient,
        coulomb=gp.coulomb_coefficient, viscous=gp.viscous_coefficient, drag_torque=gp.drag_torque,
        dynamic_viscosity=p.fluid.kinematic_viscosity * p.fluid.density,
    )  # fmt: skip
    d = float(gp.displacement)
    eta_v = float(q) / (d * omega)
    eta_hm = d * 200 * BAR / float(torque)
    assert 0.90 <= eta_v <= 0.95 and 0.85 <= eta_hm <= 0.90


# ----------------------------------------------------------------------------- cycles
@pytest.fixture(scope="module")
def static(run_case):
    return {k: run_case(a, "static_loading") for k, a in ARCHS.items()}


@pytest.fixture(scope="module")
def standby_cycle(tmp_path_factory):
    path = tmp_path_factory.mktemp("cycles") / "standby.csv"
    path.write_text(
        "# name: standby_zero_command\n"
        "# source: test: zero articulation command at standstill, 1500 rpm (standby losses only)\n"
        "time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm\n"
        "0,0,0,1500\n"
        "2,0,0,1500\n",
        encoding="utf-8",
    )
    return str(path)


@pytest.fixture(scope="module")
def standby(run_case, standby_cycle):
    return {k: run_case(a, standby_cycle) for k, a in ARCHS.items()}


@pytest.mark.parametrize("pump", list(ARCHS))
def test_static_loading_balance_and_tracking(static, pump):
    row, _, _ = static[pump]
    _, ps = resolve_architecture(ARCHS[pump])
    assert row["status"] == "ok", row["reason"]
    assert abs(row["balance_residual_J"]) <= BALANCE_TOLERANCE * abs(row["shaft_energy_J"])
    assert row["tracking_max_deg"] <= math.degrees(ps.value("requirement.tracking_max"))
    assert row["peak_pressure_bar"] < ps.value("relief.cracking") / BAR
    assert all(row[f"loss_{c}_J"] >= 0 for c in CATEGORIES)


def _steering(ts):
    """Samples while the operator turns the wheel and the LS relief is shut."""
    return (np.abs(ts.steering_wheel_rpm) > 30) & (ts.p_LS_bar < 195)


def test_gear_pump_pressure_follows_ls_plus_priority_margin(static):
    _, ts, _ = static["gear"]
    _, ps = resolve_architecture("valve_hydrostatic")
    spring = ps.value("priority_valve.spring_pressure") / BAR
    stroke = ps.value("priority_valve.stroke_pressure") / BAR
    # the pump keeps excess flow (not saturated): the priority spool regulates
    on = _steering(ts) & (ts.excess_flow_lpm > 2.0)
    assert on.sum() > 100
    margin = (ts.p_pump_bar - ts.p_LS_bar)[on]
    # spring plus the spool's stroke share, plus the CF edge's drop (< 1 bar at full flow)
    assert margin.min() >= spring - 0.2 and margin.max() <= spring + stroke + 1.0
    # and the LS pressure is the load: the fed chamber plus the port edge and hose (< 10 bar)
    load = np.where(ts.spool_deflection_deg > 0, ts.p_B_bar, ts.p_A_bar)[on]
    assert np.all((ts.p_LS_bar[on] - load > 0) & (ts.p_LS_bar[on] - load < 10))
    assert ts.p_pump_bar[on].max() > 150  # the pump follows the load up ...
    hold = (ts.time_s > 2.6) & (ts.time_s < 3.5)
    assert ts.p_pump_bar[hold].max() < spring + stroke + 1.0  # ... and back to standby in the hold


def test_ls_pump_pressure_follows_ls_plus_margin(static):
    _, ts, _ = static["load_sensing"]
    _, ps = resolve_architecture(ARCHS["load_sensing"])
    margin = ps.value("ls_pump.margin") / BAR
    on = _steering(ts)
    assert on.sum() > 100
    d = (ts.p_pump_bar - ts.p_LS_bar)[on]
    # the compensator follows an LS pressure that swings 80-205 bar at the 3 Hz oil-column
    # mode (about 2000 bar/s): it lags, so the margin is checked as a median and a spread
    assert np.median(d) == pytest.approx(margin, abs=1.0)
    assert np.mean(np.abs(d - margin) < 5.0) > 0.7
    hold = (ts.time_s > 2.6) & (ts.time_s < 3.5)
    assert np.all(np.abs(ts.p_pump_bar[hold] - margin) < 1.0)  # standby at the margin


def test_zero_command_standstill_gear_shows_only_its_standby_loss(standby):
    """Gear pump flow over the priority valve's EF edge and the bypass: hand calculation.

    Neutral: the steering unit is shut, its LS line drained. The pilot orifice passes
    q_pil = k_pil sqrt(dp_s) with dp_s = p_CF - p_LS = spring + x stroke, and the drain holds
    p_LS = (k_pil/k_drain)^2 dp_s. The EF edge, open x, passes the rest of the pump flow from
    p_P (= p_CF: the CF edge carries only the pilot flow) to the bypass pressure. Every watt the
    pump delivers is throttled; the pump adds its Wilson losses.
    """
    row, ts, _ = standby["gear"]
    _, ps = resolve_architecture("valve_hydrostatic")
    v = ps.value
    rho = v("fluid.density")
    mu = v("fluid.kinematic_viscosity") * rho
    k = lambda cd, a: cd * a * math.sqrt(2.0 / rho)  # noqa: E731
    cd = v("priority_valve.discharge_coefficient")
    k_pil = k(cd, v("priority_valve.pilot_area"))
    k_ef = k(cd, v("priority_valve.ef_area"))
    k_dr = k(v("steering_unit.discharge_coefficient"), v("steering_unit.ls_drain_area"))
    d = v("gear_pump.displacement")  # per radian
    omega = 1500 * math.pi / 30
    x = 0.5
    for _ in range(50):  # x from the EF balance (converges in a few passes)
        dps = v("priority_valve.spring_pressure") + x * v("priority_valve.stroke_pressure")
        p_p = dps * (1.0 + (k_pil / k_dr) ** 2)
        q_leak = v("gear_pump.slip_coefficient") * d * p_p / mu
        q_pump = d * omega - q_leak
        x = (q_pump - k_pil * math.sqrt(dps)) / (k_ef * math.sqrt(p_p - v("excess_flow.bypass_pressure")))
    t_loss = (
        v("gear_pump.coulomb_coefficient") * d * p_p
        + v("gear_pump.viscous_coefficient") * mu * d * omega
        + v("gear_pump.drag_torque")
    )
    hand = {"throttling": q_pump * p_p, "pump_volumetric": q_leak * p_p, "pump_torque": t_loss * omega}

    assert row["status"] == "ok", row["reason"]
    late = ts.time_s > 1.0  # after any start-up transient
    # 1 %: the model rounds the spool's stops and the drain edge's corner (0.5 % in p_P here);
    # the leakage loss goes with p_P^2: 2 %
    assert ts.p_pump_bar[late].mean() == pytest.approx(p_p / BAR, rel=0.01)
    for c, w in hand.items():
        assert ts[f"loss_{c}_W"][late].mean() == pytest.approx(w, rel=0.02 if c == "pump_volumetric" else 0.01), c
    assert ts.shaft_power_W[late].mean() == pytest.approx(sum(hand.values()), rel=0.01)
    # nothing else: no motion, no relief, no line flow
    assert abs(row["actuator_work_J"]) < 1e-3 * row["shaft_energy_J"]
    for c in ("relief", "friction", "line", "charge", "electric", "mechanical"):
        assert row[f"loss_{c}_J"] < 1e-3 * row["shaft_energy_J"], c
    # the excess flow over the bypass is the bulk of it: EF flow ~ the whole pump flow
    assert ts.excess_flow_lpm[late].mean() == pytest.approx((q_pump - k_pil * math.sqrt(dps)) * 6e4, rel=0.01)


def test_zero_command_standstill_ls_pump_stands_by_at_its_margin(standby):
    """Load-sensing pump: p_P = p_LS + margin, delivering only the pilot flow: far below the gear pump."""
    row, ts, _ = standby["load_sensing"]
    _, ps = resolve_architecture(ARCHS["load_sensing"])
    v = ps.value
    assert row["status"] == "ok", row["reason"]
    late = ts.time_s > 1.0
    assert np.all(np.abs(ts.p_pump_bar[late] - ts.p_LS_bar[late] - v("ls_pump.margin") / BAR) < 0.2)
    # the pilot orifice passes k sqrt(p_CF - p_LS); it is all the pump delivers
    rho = v("fluid.density")
    dps = (ts.p_CF_bar - ts.p_LS_bar)[late].mean() * BAR
    q_pil = v("priority_valve.discharge_coefficient") * v("priority_valve.pilot_area") * math.sqrt(2 * dps / rho)
    assert ts.pump_flow_lpm[late].mean() == pytest.approx(q_pil * 6e4, rel=0.02)
    # throttling is that flow from p_P to tank
    assert ts.loss_throttling_W[late].mean() == pytest.approx(q_pil * ts.p_pump_bar[late].mean() * BAR, rel=0.02)
    gear_row = standby["gear"][0]
    assert row["shaft_energy_J"] < 0.7 * gear_row["shaft_energy_J"]


def test_short_loading_converges_with_its_tightened_tolerance(run_case):
    """The architecture's tolerance_factor (0.1) holds short_loading, whose steering unit sits near
    its overlap edge for seconds: ten times tighter still changes every energy category by less
    than 0.5 % (of itself, or of the shaft energy for those under 1 % of it). At the factor 1 the
    shaft energy came out 3.7 % low (the comment in valve_hydrostatic.py)."""
    from effcompare.architectures.valve_hydrostatic import ValveHydrostatic

    assert ValveHydrostatic.tolerance_factor == pytest.approx(0.1)
    r1, _, _ = run_case("valve_hydrostatic", "short_loading", solver={"record": False})
    r2, _, _ = run_case("valve_hydrostatic", "short_loading", solver={"record": False, "rtol": 1e-4, "atol": 1e-4})
    shaft = r2["shaft_energy_J"]
    for k in ["shaft_energy_J", "actuator_work_J", *[f"loss_{c}_J" for c in CATEGORIES]]:
        ref = max(abs(r2[k]), 0.01 * shaft)
        assert abs(r1[k] - r2[k]) <= 0.005 * ref + 1e-9, (k, r1[k], r2[k])
