"""Valve-controlled hydrostatic steering: the stock steering of a compact loader (baseline).

Circuit (domain notes, "Baseline: valve-controlled hydrostatic steering")::

    engine -> pump --(P)--> priority valve --CF--> supply hose --> orbital steering unit --> cylinder
                                   |                                    |  (LS line back to the
                                   +--EF--> implement open centre       |   priority valve spring)
                                            at its bypass pressure      +--> tank

* Pump (``pump.type``): ``gear``, a fixed-displacement gear pump with Wilson-type volumetric and
  torque losses (``components.valves.gear_pump``); or ``load_sensing``, a variable piston pump
  whose compensator holds ``p_P = p_LS + ls_pump.margin`` (low-pressure standby when the LS line
  is drained): the swash plate moves at a rate set by the margin error (integral action, with a
  damping term on the rate of p_P), losses from the same loss map as dc_pump; its excess-flow
  port is blocked (the implement valve of such a machine is closed-centre; idle here). A main
  relief protects the pump outlet.
* Priority valve (dynamic, load-sensing): a spool between the spring plus LS pressure and the CF
  pressure; its target position is the force balance, which it follows with a first-order lag
  (``priority_valve.response_time``). Its CF edge closes as its EF edge opens. A pilot orifice
  feeds the LS line from CF (the "dynamic" LS flow).
* Steering unit (closed-centre, non-reaction, load-sensing): the operator turns the spool; the
  gerotor meter turns the sleeve at (meter flow)/(displacement); their relative angle, the
  deflection theta, opens the inlet edge (CF -> meter node M), the cylinder-port edge (M -> the
  fed chamber), the return edge (other chamber -> tank) and the LS edge (M <-> LS), and closes
  the LS drain (LS -> tank, open in neutral). An LS relief (pilot relief on the LS line) limits
  the steering pressure to its setting plus the priority margin; shock valves protect both
  chambers, anti-cavitation checks refill them from tank.
* Operator: wheel speed = feedforward of the commanded articulation rate (the flow it needs over
  the meter displacement) + a proportional correction on articulation error (closing the loop
  by eye, blind to errors below a dead band), limited to a largest hand-wheel speed; he feels
  the deflection stop and cannot turn the wheel past it; when he is not steering he lets go and
  the centring springs return the spool to neutral. The commanded rate is the slope of the
  table's linear interpolation (no ``control.rate_window``: a staircase that jumps at every row),
  so adaptive steps land on every cycle row. Not used here: the rate differentiated over 20 ms,
  as dc_pump's controller does, moves short_loading's shaft energy by +7 % (throttling 42.1 ->
  45.9 kJ, actuator 1,741 -> 1,689 J): this operator model reacts strongly to the rate's shape
  (not investigated; its release of the wheel is a threshold on the rate).
* Cylinder, friction, lines, mechanics: as dc_pump (same parameter paths; components.cylinder).

Sign: theta > 0 (wheel to the left) feeds the rod side B: positive articulation (left).

Power flows, each >= 0, close exactly at every instant (tests/architectures):

    shaft = pump T*omega
          = actuator + pump_volumetric + pump_torque (pump's own losses)
            + throttling (priority CF edge, EF edge, the excess flow over its bypass pressure,
              pilot, inlet, port, return, LS and drain edges, spool and piston leakage,
              anti-cavitation and cavitation make-up)
            + line (supply, cylinder and return hoses)
            + relief (LS relief, shock valves, pump relief)
            + friction (actuator seals) + d/dt(stored compression energy)

The excess flow a fixed pump keeps delivering is booked as throttling: across the priority
valve's EF edge, Q_EF (p_P - p_bypass), and over the bypass pressure downstream (the implement
valve's open centre and neutral check to tank), Q_EF p_bypass. Both parts are also signals
(``priority_ef_loss_W``, ``bypass_loss_W``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..components.cylinder import cylinder_force, cylinder_motion
from ..components.hydraulics import (
    cavitation_flow,
    chamber_pressure_rate,
    line_resistance,
    orifice_flow,
    relief_flow,
    stored_energy,
)
from ..components.pump import LossMapPump
from ..components.smooth import sclip01, spos
from ..components.valves import (
    gear_pump,
    opening,
    orifice_line_flow,
    priority_spool_target,
    soft_limit,
    spool_area,
)
from ..deferred import jax, jnp
from ..limits import Limit, SizingAxis
from ..mechanics import Inputs
from .base import Architecture, Evaluation, zero_losses

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree

BAR = 1e5
PUMP_TYPES = ("gear", "load_sensing")
_STATES = ("p_P", "p_CF", "p_M", "p_LS", "p_A", "p_B", "deflection", "priority_spool")
_SCALES = (1e7, 1e7, 1e7, 1e7, 1e7, 1e7, 0.01, 1.0)


class ValveHydrostatic(Architecture):
    name = "valve_hydrostatic"
    hydraulic = True
    description = "valve-controlled hydrostatic steering: pump, priority valve, LS orbital steering unit"
    state_names: tuple[str, ...] = _STATES
    state_scale: tuple[float, ...] = _SCALES
    # Near its overlap edge (the operator holding the wheel, the spool a fraction of a degree
    # inside inlet_open) the steering unit's LS pressure follows the deflection steeply: at the
    # default rtol 1e-3 short_loading's shaft energy came out 3.7 % low against a 0.125 ms fixed
    # step (a 10 bar lower pump pressure for 2 s after t = 23.4 s); at 1e-4 it agrees within
    # 0.05 %, still in a fifth of the fixed step's steps (tests/architectures/test_valve_hydrostatic.py)
    tolerance_factor = 0.1
    extra_columns = {
        "p_pump_bar": "p_pump_bar",
        "p_CF_bar": "p_CF_bar",
        "p_LS_bar": "p_LS_bar",
        "spool_deflection_deg": "spool_deflection_deg",
        "steering_wheel_rpm": "steering_wheel_rpm",
        "priority_spool_frac": "priority_spool_frac",
        "excess_flow_lpm": "excess_flow_lpm",
        "control_flow_lpm": "control_flow_lpm",
        "swash_frac": "swash_frac",
    }
    limits = (
        Limit(
            name="low_pressure",
            metric="min_low_pressure_bar",
            threshold=("requirement.low_pressure_min",),
            direction="min",
            quantity="a cylinder chamber",
            unit="bar",
            si_to_metric=1.0 / BAR,
            digits=2,
            consequence="(cavitation: the anti-cavitation checks cannot keep it filled)",
        ),
        Limit(
            name="relief",
            metric="peak_pressure_bar",
            threshold=("relief.cracking",),
            direction="max",
            quantity="peak pressure",
            unit="bar",
            what="the shock valves' opening pressure",
            si_to_metric=1.0 / BAR,
            inclusive=True,
        ),
    )
    # the pump is what a valve-controlled system is sized by: too small and the articulation
    # cannot follow its command; larger costs standby flow (gear) or size and leakage (LS)
    _PUMP_AXES = {
        "gear": SizingAxis("gear_pump.displacement", 0.6, 1.4, 5, safer="larger", limits=("tracking",),
                           note="the fixed pump's flow must cover the steering demand; the rest is excess flow"),
        "load_sensing": SizingAxis("ls_pump.displacement", 0.6, 1.4, 5, safer="larger", limits=("tracking",),
                                   note="the variable pump's largest flow must cover the steering demand"),
    }
    sizing_axes = (_PUMP_AXES["gear"],)
    # the operator model's correction (his own limits, the largest wheel speed and the deflection
    # stop, are in the model); the steering unit meters flow by wheel speed, whatever the engine
    # speed, so nothing is scheduled over it
    tunable: tuple[str, ...] = ("operator.gain", "operator.feedforward")

    def __init__(self, paramset):
        super().__init__(paramset)
        self.geometry = paramset.choice("joint.geometry")
        self.arrangement = paramset.choice("cylinder.arrangement")
        self.pump_type = paramset.choice("pump.type")
        if self.pump_type not in PUMP_TYPES:  # the parameter file's options may list more
            from ..errors import InputError

            raise InputError(
                f"key 'pump.type': value '{self.pump_type}' is not one of {', '.join(PUMP_TYPES)}",
                key="pump.type",
            )
        if self.pump_type == "load_sensing":
            self.state_names = _STATES + ("swash",)
            self.state_scale = _SCALES + (1.0,)
            self.pump_model = LossMapPump.from_file(paramset.files["ls_pump.loss_map"].file)
            self.loss_map = self.pump_model.loss_map
            self.loss_poly = self.pump_model.poly
        self.sizing_axes = (self._PUMP_AXES[self.pump_type],)

    # ------------------------------------------------------------------ pieces
    def _ls_pump(self, beta, omega, p_out, p):
        """Variable pump on the loss map (components.pump, as dc_pump's, its outlet at the node):
        delivered flow, torque, losses, leakage conductance."""
        scale = p["ls_pump.loss_scale"] if "ls_pump.loss_scale" in p else None  # the synthetic map's uncertainty
        f = self.pump_model(beta, omega, p_out, displacement=p.ls_pump.displacement, loss_scale=scale)
        return f.flow, f.torque, f.loss_volumetric, f.loss_torque, f.conductance

    def _gear_pump(self, p_out, omega, p):
        gp = p.gear_pump
        mu = p.fluid.kinematic_viscosity * p.fluid.density
        return gear_pump(
            p_out,
            0.0,
            omega,
            displacement=gp.displacement,
            slip=gp.slip_coefficient,
            coulomb=gp.coulomb_coefficient,
            viscous=gp.viscous_coefficient,
            drag_torque=gp.drag_torque,
            dynamic_viscosity=mu,
        )

    def _k(self, area, p):
        """Orifice coefficient k = cd A sqrt(2/rho), Q = k sqrt(dp) [m^3/(s Pa^0.5)]."""
        return p.steering_unit.discharge_coefficient * area * math.sqrt(2.0) / jnp.sqrt(p.fluid.density)

    def _drain_area(self, theta_abs, p):
        su = p.steering_unit
        return su.ls_drain_area * (1.0 - opening(theta_abs, open_at=0.0, full_at=su.ls_drain_closed))

    # ------------------------------------------------------------------ interface
    def initial_state(self, p: ParamTree, inp: Inputs, phi0: Real) -> jax.Array:
        """Standby at zero deflection: the hand calculation of the standby point.

        LS line: the pilot flow from CF drains through the neutral LS drain, so
        p_LS = r (p_CF - p_LS) with r = (k_pilot/k_drain)^2. Priority spool: p_CF - p_LS equals
        the spring pressure plus x times the stroke pressure. Gear pump: the EF edge at x passes
        the pump flow less the pilot flow to the bypass pressure; load-sensing pump: p_P = p_LS +
        margin and the CF edge at (1 - x) passes the pilot flow from p_P to p_CF. Solved by a
        damped fixed-point iteration (40 passes); the chambers start at tank pressure (no force),
        the cylinder's piston leakage having equalised them. What the smooth laws add to this
        settles within the first tenth of a second of a run.
        """
        pv = p.priority_valve
        omega = p.pump.speed_ratio * inp.engine_speed
        cd = pv.discharge_coefficient
        k_of = lambda a: cd * a * math.sqrt(2.0) / jnp.sqrt(p.fluid.density)  # noqa: E731
        k_pil = k_of(pv.pilot_area)
        k_drain = self._k(self._drain_area(jnp.zeros_like(phi0), p), p)
        r = (k_pil / k_drain) ** 2
        x = 0.5 + jnp.zeros_like(phi0)
        beta = 0.05 + jnp.zeros_like(phi0)
        for _ in range(40):
            d = pv.spring_pressure + x * pv.stroke_pressure
            p_ls = r * d
            p_cf = p_ls + d
            q_pil = k_pil * jnp.sqrt(d)
            if self.pump_type == "gear":
                p_p = p_cf + (q_pil / (k_of(pv.cf_area) * (1.0 - x))) ** 2
                q_pump = self._gear_pump(p_p, omega, p)[0]
                x_new = (q_pump - q_pil) / (k_of(pv.ef_area) * jnp.sqrt(p_p - p.excess_flow.bypass_pressure))
            else:
                p_p = p_ls + p.ls_pump.margin
                open_cf = q_pil / (k_of(pv.cf_area) * jnp.sqrt(jnp.maximum(p_p - p_cf, 1e3)))
                x_new = 1.0 - open_cf
                g = self._ls_pump(beta, omega, p_p, p)[4]
                beta = 0.5 * beta + 0.5 * (q_pil + g * p_p) / (p.ls_pump.displacement * omega)
            x = 0.5 * x + 0.5 * jnp.clip(x_new, 0.005, 0.995)
        z = jnp.zeros_like(phi0)
        state = [p_p, p_cf, z, p_ls, z, z, z, x]
        if self.pump_type == "load_sensing":
            state.append(beta)
        return jnp.stack(state)

    def evaluate(self, x: jax.Array, phi: jax.Array, phi_dot: jax.Array, inp: Inputs, p: ParamTree) -> Evaluation:
        pP, pCF, pM, pLS, p1, p2, theta, xpv = (x[i] for i in range(8))
        fl, cyl, su, pv, num = p.fluid, p.cylinder, p.steering_unit, p.priority_valve, p.numerics
        K, rho = fl.bulk_modulus, fl.density
        mu = fl.kinematic_viscosity * rho
        m = cylinder_motion(phi, phi_dot, p, geometry=self.geometry, arrangement=self.arrangement)
        a1, a2, s, dsdphi, sdot, v1, v2, v1dot, v2dot = m
        ln = p.lines
        omega = p.pump.speed_ratio * inp.engine_speed
        d_meter = su.displacement
        orf = dict(cd=su.discharge_coefficient, density=rho, p_transition=num.p_transition)
        orf_pv = dict(cd=pv.discharge_coefficient, density=rho, p_transition=num.p_transition)

        # --- operator: wheel speed from the articulation command
        op = p.operator
        err = inp.articulation_cmd - phi
        # the eye does not see errors below the dead band (smooth: e - db tanh(e/db))
        err_seen = err - op.deadband * jnp.tanh(err / op.deadband)
        rate_int = op.feedforward * inp.articulation_cmd_rate + op.gain * err_seen  # [rad/s]
        # turning left (rate > 0) fills the rod side B, to the right the piston side A
        fill_area = a2 + (a1 - a2) * jax.nn.sigmoid(-rate_int / 1e-3)
        w_int = soft_limit(rate_int * (-dsdphi) * fill_area / d_meter, op.max_wheel_speed)
        # the spool meets its stop at max_deflection: the hand feels it and slows down
        stop = dict(open_at=0.8 * su.max_deflection, full_at=su.max_deflection)
        w_eps = 1e-2  # [rad/s]
        w_hand = spos(w_int, w_eps) * (1.0 - opening(theta, **stop)) - spos(-w_int, w_eps) * (
            1.0 - opening(-theta, **stop)
        )
        # when he is not steering he holds no torque on the wheel: the centring springs turn the
        # spool back to the sleeve (neutral), so the unit does not keep signalling a held load
        release = jnp.exp(-((w_int / op.release_speed) ** 2))
        w_wheel = w_hand - release * theta / su.centring_time

        # --- steering unit metering edges (areas from the deflection)
        # |theta| rounded at 0 (sqrt(theta^2 + eps^2): no offset at the metering angles; every
        # edge that opens both ways is shut near 0 anyway)
        th_abs = jnp.sqrt(theta * theta + num.deflection_rounding**2)
        inl = dict(open_at=su.inlet_open, full_at=su.inlet_full)
        prt = dict(open_at=su.port_open, full_at=su.port_full)
        a_in = spool_area(su.inlet_area, th_abs, **inl)
        a_mb = spool_area(su.port_area, theta, **prt)  # M -> B (left)
        a_ma = spool_area(su.port_area, -theta, **prt)  # M -> A (right)
        a_at = spool_area(su.return_area, theta, **prt)  # A -> T (left)
        a_bt = spool_area(su.return_area, -theta, **prt)  # B -> T (right)
        a_ls = spool_area(su.ls_area, th_abs, open_at=su.ls_open, full_at=su.ls_full)
        a_dr = self._drain_area(th_abs, p)

        r_sup = line_resistance(ln.supply_length, ln.supply_diameter, mu)
        r_cyl = line_resistance(ln.length, ln.diameter, mu)
        r_ret = r_cyl + line_resistance(ln.return_length, ln.return_diameter, mu)
        q_in = orifice_line_flow(a_in, pCF - pM, resistance=r_sup, **orf)  # CF -> M
        q_mb = orifice_line_flow(a_mb, pM - p2, resistance=r_cyl, **orf)
        q_ma = orifice_line_flow(a_ma, pM - p1, resistance=r_cyl, **orf)
        q_at = orifice_line_flow(a_at, p1, resistance=r_ret, **orf)
        q_bt = orifice_line_flow(a_bt, p2, resistance=r_ret, **orf)
        q_ls = orifice_flow(a_ls, pM - pLS, **orf)  # M -> LS (negative: pilot flow into M)
        q_dr = orifice_flow(a_dr, pLS, **orf)  # LS -> T
        q_spool_leak = su.leakage * pM  # M -> T, spool-sleeve clearance
        lsr = p.ls_relief
        q_lsr = relief_flow(pLS, 0.0, cracking=lsr.cracking, gain=lsr.gain, eps=num.relief_rounding)
        # the gerotor meter carries the flow to the cylinder and turns the sleeve
        w_sleeve = (q_mb - q_ma) / d_meter
        dtheta = w_wheel - w_sleeve

        # --- priority valve
        x_eq = priority_spool_target(pCF, pLS, spring_pressure=pv.spring_pressure, stroke_pressure=pv.stroke_pressure)
        dxpv = (x_eq - xpv) / pv.response_time
        a_cf = pv.cf_area * jnp.clip(1.0 - xpv, 0.0, 1.0)
        q_cf = orifice_flow(a_cf, pP - pCF, **orf_pv)  # P -> CF
        q_pil = orifice_flow(pv.pilot_area, pCF - pLS, **orf_pv)  # CF -> LS
        p_byp = p.excess_flow.bypass_pressure
        if self.pump_type == "gear":
            # EF -> implement open centre; its neutral check lets nothing flow back
            a_ef = pv.ef_area * jnp.clip(xpv, 0.0, 1.0)
            q_ef = orifice_flow(a_ef, spos(pP - p_byp, num.relief_rounding), **orf_pv)
        else:
            q_ef = jnp.zeros_like(pP)  # closed-centre implement valve, idle: EF port blocked

        # --- cylinder: shock valves, anti-cavitation checks, piston leakage
        rv, ac = p.relief, p.anticavitation
        q_r1 = relief_flow(p1, 0.0, cracking=rv.cracking, gain=rv.gain, eps=num.relief_rounding)
        q_r2 = relief_flow(p2, 0.0, cracking=rv.cracking, gain=rv.gain, eps=num.relief_rounding)
        # make-up laws near tank pressure: rounded over makeup_rounding, not relief_rounding, so
        # that nodes resting at 0 bar draw no phantom flow
        q_ac1 = relief_flow(0.0, p1, cracking=ac.cracking, gain=ac.gain, eps=num.makeup_rounding)
        q_ac2 = relief_flow(0.0, p2, cracking=ac.cracking, gain=ac.gain, eps=num.makeup_rounding)
        q_leak = cyl.leakage * (p1 - p2)
        cav = dict(vapour_pressure=num.vapour_pressure, gain=num.cavitation_gain, eps=num.makeup_rounding)
        q_vP, q_vCF, q_vM, q_vLS = (cavitation_flow(pp, **cav) for pp in (pP, pCF, pM, pLS))

        # --- pump and its relief valve
        if self.pump_type == "gear":
            q_pump, t_pump, loss_vol, loss_torque = self._gear_pump(pP, omega, p)
            beta = jnp.ones_like(pP)
        else:
            beta = x[8]
            q_pump, t_pump, loss_vol, loss_torque, _ = self._ls_pump(beta, omega, pP, p)
        prv = p.pump_relief
        q_pr = relief_flow(pP, 0.0, cracking=prv.cracking, gain=prv.gain, eps=num.relief_rounding)

        # --- pressure build-up
        v_pump = p.pump.outlet_volume
        qP = q_pump - q_cf - q_ef - q_pr + q_vP
        qCF = q_cf - q_in - q_pil + q_vCF
        qM = q_in - q_mb - q_ma - q_ls - q_spool_leak + q_vM
        qLS = q_pil + q_ls - q_dr - q_lsr + q_vLS
        q1 = q_ma - q_at - q_r1 + q_ac1 - q_leak
        q2 = q_mb - q_bt - q_r2 + q_ac2 + q_leak
        dpP = chamber_pressure_rate(pP, v_pump, 0.0, qP, K)
        dpCF = chamber_pressure_rate(pCF, pv.cf_volume, 0.0, qCF, K)
        dpM = chamber_pressure_rate(pM, su.meter_volume, 0.0, qM, K)
        dpLS = chamber_pressure_rate(pLS, ln.ls_volume, 0.0, qLS, K)
        dp1 = chamber_pressure_rate(p1, v1, v1dot, q1, K)
        dp2 = chamber_pressure_rate(p2, v2, v2dot, q2, K)

        dx = [dpP, dpCF, dpM, dpLS, dp1, dp2, dtheta, dxpv]
        if self.pump_type == "load_sensing":
            # LS compensator: its spool compares p_P - p_LS with the margin spring and feeds or
            # drains the control piston, so the swash plate moves at a rate set by the error
            # (integral action; full-stroke time at an error of control_band and more). The
            # damping_time term (the spool also sees the rate of p_P, through its damping
            # orifice) damps the loop of swash plate and pump-node pressure.
            lsp = p.ls_pump
            err = (pLS + lsp.margin - pP - lsp.damping_time * dpP) / lsp.control_band
            rate = soft_limit(err, 1.0) / lsp.stroke_time
            room_up = sclip01((1.0 - beta) / 0.02, 0.05)
            room_down = sclip01(beta / 0.02, 0.05)
            dx.append(spos(rate, 1e-3) * room_up - spos(-rate, 1e-3) * room_down)

        # --- actuator force, friction (eq. 10), joint torque
        force = cylinder_force(p1, p2, m, p)

        # --- power flows
        line_in = r_sup * q_in**2
        line_mb, line_ma = r_cyl * q_mb**2, r_cyl * q_ma**2
        line_at, line_bt = r_ret * q_at**2, r_ret * q_bt**2
        thr = {
            "priority_cf": q_cf * (pP - pCF),
            "priority_ef": q_ef * (pP - p_byp),
            "bypass": q_ef * p_byp,
            "pilot": q_pil * (pCF - pLS),
            "inlet": q_in * (pCF - pM) - line_in,
            "port": q_mb * (pM - p2) - line_mb + q_ma * (pM - p1) - line_ma,
            "return": q_at * p1 - line_at + q_bt * p2 - line_bt,
            "ls": q_ls * (pM - pLS) + q_dr * pLS,
            "leakage": q_spool_leak * pM + q_leak * (p1 - p2),
            # refill from tank (0 bar) into a node below it; see cavitation_flow
            "makeup": -(q_ac1 * p1 + q_ac2 * p2 + q_vP * pP + q_vCF * pCF + q_vM * pM + q_vLS * pLS),
        }
        shaft = t_pump * omega
        losses = zero_losses(pP)
        losses.update(
            pump_volumetric=loss_vol,
            pump_torque=loss_torque,
            throttling=sum(thr.values()),
            line=line_in + line_mb + line_ma + line_at + line_bt,
            relief=q_lsr * pLS + q_r1 * p1 + q_r2 * p2 + q_pr * pP,
            friction=force.friction * sdot,
        )
        stored = (
            stored_energy(pP, v_pump, K)
            + stored_energy(pCF, pv.cf_volume, K)
            + stored_energy(pM, su.meter_volume, K)
            + stored_energy(pLS, ln.ls_volume, K)
            + stored_energy(p1, v1, K)
            + stored_energy(p2, v2, K)
        )
        flows = {
            "pump": q_pump, "cf": q_cf, "ef": q_ef, "pilot": q_pil, "inlet": q_in, "port_B": q_mb,
            "port_A": q_ma, "return_A": q_at, "return_B": q_bt, "ls": q_ls, "ls_drain": q_dr,
            "spool_leak": q_spool_leak, "ls_relief": q_lsr, "pump_relief": q_pr, "relief_A": q_r1, "relief_B": q_r2,
            "anticav_A": q_ac1, "anticav_B": q_ac2, "piston_leak": q_leak,
            "cav_P": q_vP, "cav_CF": q_vCF, "cav_M": q_vM, "cav_LS": q_vLS,
        }  # fmt: skip
        signals = {
            "p_A_bar": p1 / BAR,
            "p_B_bar": p2 / BAR,
            "p_pump_bar": pP / BAR,
            "p_CF_bar": pCF / BAR,
            "p_M_bar": pM / BAR,
            "p_LS_bar": pLS / BAR,
            "spool_deflection_deg": jnp.degrees(theta),
            "steering_wheel_rpm": w_wheel * 30.0 / math.pi,
            "priority_spool_frac": xpv,
            "swash_frac": beta,
            "pump_flow_lpm": q_pump * 6e4,
            "control_flow_lpm": q_cf * 6e4,
            "excess_flow_lpm": q_ef * 6e4,
            "priority_ef_loss_W": thr["priority_ef"],
            "bypass_loss_W": thr["bypass"],
            "actuator_position_m": s,
            "actuator_velocity_m_s": sdot,
            "actuator_force_N": force.hydraulic,
            "peak_pressure_Pa": jnp.maximum(jnp.maximum(p1, p2), jnp.maximum(pP, pCF)),
            "low_pressure_Pa": jnp.minimum(p1, p2),
            **{f"q_{k}_m3_s": v for k, v in flows.items()},
            **{f"throttling_{k}_W": v for k, v in thr.items()},
        }
        return Evaluation(jnp.stack(dx), force.joint_torque, shaft, force.power, losses, jnp.asarray(stored), signals)
