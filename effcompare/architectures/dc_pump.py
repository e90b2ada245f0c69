"""Pump displacement-controlled (DC) steer-by-wire steering (paper section 2 and 3.1).

Closed circuit: a variable pump/motor (four quadrants) whose ports are connected by two lines
to the piston side (node 1, "A") and rod side (node 2, "B") of the steering cylinder. Two
pilot-operated check valves connect each side to a low-pressure node kept near 25 bar by a
fixed charge pump, a low-pressure relief and (optionally, volume 0 = none) a gas accumulator;
relief valves protect both cylinder sides (to the low-pressure node). A servovalve (2nd order,
eq. 16) strokes the swash plate; a controller on articulation angle sets the displacement, with
our feedforward of the command rate (``control.feedforward``). ``control.schedule`` picks it:

* ``"tuned"`` (default): the protections of a production pump control. The position term is a
  flow gain [L/min per deg] read from ``[control.table]`` by engine speed (``jnp.interp`` over
  three speeds), divided by the pump's full flow at that speed, so the loop does not change with
  engine speed or pump size (a displacement gain set for 1500 rpm is 1.7x as stiff at 2600 rpm).
  The feedforward uses the area of the side at the higher pressure, the side that meters the
  motion (against an opposing load the filled side; when the load drives the frame, the side
  the pump draws from, while the other refills through its check valve).
  High-pass load-pressure feedback (``control.pressure_feedback``, a conductance, on p_A - p_B
  less its low-pass over ``control.pressure_feedback_time``: the state ``dp_filt``) damps the
  oil-column mode (the frame on the oil springs, about 17-19 rad/s with damping ratio 0.05-0.09
  without it), as a leakage across the cylinder would, without a position error under a steady
  load. A pressure cut-off takes the displacement that fills a side back as that side's pressure,
  led by its rate over ``control.cutoff_lead``, nears ``control.pressure_limit`` (over
  ``control.cutoff_band``; a smooth min), as the cut-off of a variable pump in service does.
* ``"fixed"``: the hand-set proportional controller of section 5 (``control.gain`` per radian
  inside a tanh, ``control.rate_gain``, the feedforward), the same at every engine speed.

The command rate is the command's change over the last ``control.rate_window`` (20 ms;
``solver.command_rate``): continuous, where the slope of the table's linear interpolation jumps
at every row and kicks the servovalve at every row of a rounded corner (``rate_window = 0``
selects that slope).

Sign: beta > 0 makes the pump deliver into side A (extends the actuator, articulation to the
right); a positive (left) articulation is made with beta < 0 and rod-side pressure.

Power flows, each >= 0, close exactly at every instant (tests/architectures):

    shaft = main pump T*omega + charge pump T*omega
          = actuator + pump_volumetric + pump_torque + line + throttling (check valves, piston
            leakage, swash control flow) + relief (cylinder reliefs) + charge (charge pump losses
            and its relief flow) + friction (actuator seals) + d/dt(stored compression energy)
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..components.accumulator import accumulator_capacitance, accumulator_energy
from ..components.cylinder import cylinder_areas, cylinder_force, cylinder_motion  # noqa: F401  (cylinder_areas: for plug-in authors)
from ..components.hydraulics import (
    cavitation_flow,
    chamber_pressure_rate,
    line_resistance,
    orifice_flow,  # noqa: F401  (re-exported for plug-in authors)
    pocv_flow,
    pocv_lift,
    relief_flow,
    stored_energy,
)
from ..components.pump import LossMapPump
from ..components.smooth import sabs, spos
from ..deferred import jax, jnp
from ..limits import Limit, SizingAxis
from ..mechanics import Inputs
from .base import Architecture, Evaluation, tracking_reasons, zero_losses  # noqa: F401  (tracking_reasons: for plug-in authors)

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree

BAR = 1e5
# rounding of the pressure cut-off's min (in swash fraction)
CUTOFF_ROUNDING = 0.02
# pressure difference over which the tuned feedforward's metering side blends from B to A [Pa]
METER_SIDE_ROUNDING = 3.0 * BAR


class DCPump(Architecture):
    name = "dc_pump"
    hydraulic = True
    description = "pump displacement-controlled steer-by-wire (closed circuit, variable pump)"
    # dp_filt: the tuned controller's low-passed load pressure p_A - p_B (its high-pass pressure
    # feedback is p_A - p_B - dp_filt); a controller signal, it stores no energy
    state_names = ("p_A", "p_B", "p_LP", "spool", "spool_rate", "swash", "check_lift_A", "check_lift_B", "dp_filt")
    state_scale = (1e7, 1e7, 1e6, 1.0, 500.0, 1.0, 1e-3, 1e-3, 1e7)
    extra_columns = {"p_LP_bar": "p_LP_bar", "swash_frac": "swash_frac"}
    # At the relief setting the relief flow follows the pressure at its gain (10 L/min per bar): the
    # default rtol 1e-3 of 275 bar lets each step's pressure be 0.27 bar off, ~3 L/min of relief
    # flow. On generated cycles that ride the relief, runs with steps up to max_step (sweeps) came
    # out up to 0.35 % off a tight solve in shaft energy at rtol 1e-3 and 0.06 % at 3e-4, for
    # 1.1-1.2x the attempts (static_loading 473 against 394)
    rtol_factor = 0.3
    limits = (
        Limit(
            name="low_pressure",
            metric="min_low_pressure_bar",
            threshold=("requirement.low_pressure_min",),
            direction="min",
            quantity="low pressure",
            unit="bar",
            si_to_metric=1.0 / BAR,
            consequence="(cavitation risk at the pump inlet)",
        ),
        # the cylinder reliefs vent to the low-pressure side: they open at their setting above it
        Limit(
            name="relief",
            metric="peak_pressure_bar",
            threshold=("relief.cracking", "low_pressure.relief_cracking"),
            direction="max",
            quantity="peak pressure",
            unit="bar",
            what="the relief opening pressure",
            si_to_metric=1.0 / BAR,
            inclusive=True,
        ),
    )
    sizing_axes = (
        SizingAxis("pump.displacement", 0.6, 1.4, 5, safer="larger", limits=("tracking",),
                   note="the main pump's flow sets how fast the articulation can follow its command"),
        SizingAxis("charge_pump.displacement", 0.5, 1.5, 5, safer="larger", limits=("low_pressure",),
                   note="the charge pump covers the cylinder's differential flow, leakage and swash control "
                   "flow, or the low side sags; it runs all the time, so it is the largest standby loss"),
    )
    # the tuned controller's gains (control.schedule = "tuned"); control.pressure_limit is a
    # setting against the relief, not a gain
    tunable: tuple[str, ...] = (
        "control.table.flow_gain_1",
        "control.table.flow_gain_2",
        "control.table.flow_gain_3",
        "control.feedforward",
        "control.pressure_feedback",
        "control.pressure_feedback_time",
        "control.cutoff_band",
        "control.cutoff_lead",
    )

    # the hand-set controller's gains (control.schedule = "fixed")
    hand_set_gains: tuple[str, ...] = ("control.gain", "control.rate_gain", "control.feedforward")

    def __init__(self, paramset):
        super().__init__(paramset)
        self.geometry = paramset.choice("joint.geometry")
        self.arrangement = paramset.choice("cylinder.arrangement")
        self.schedule = paramset.choice("control.schedule")
        self.pump_model = LossMapPump.from_file(paramset.files["pump.loss_map"].file)
        self.loss_map = self.pump_model.loss_map
        self.loss_poly = self.pump_model.poly

    # ------------------------------------------------------------------ pieces
    def pump(
        self, beta: Real, omega: Real, dp_ch: Real, r_line: Real, p: ParamTree
    ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
        """Main pump (components.pump) with a hose of resistance ``r_line`` on each port: flow into
        node 1, port pressure difference, torque, volumetric and torque loss."""
        scale = p["pump.loss_scale"] if "pump.loss_scale" in p else None  # the synthetic map's uncertainty
        f = self.pump_model(beta, omega, dp_ch, displacement=p.pump.displacement, loss_scale=scale,
                            line_resistance=r_line)
        return f.flow, f.port_dp, f.torque, f.loss_volumetric, f.loss_torque

    def controller(
        self,
        phi: jax.Array,
        phi_dot: jax.Array,
        dsdphi: jax.Array,
        a1: jax.Array,
        a2: jax.Array,
        omega: jax.Array,
        p1: jax.Array,
        p2: jax.Array,
        dp1: Real,
        dp2: Real,
        dp_filt: jax.Array,
        inp: Inputs,
        p: ParamTree,
    ) -> tuple[jax.Array, jax.Array, dict[str, jax.Array]]:
        """Swash-plate command, the rate of the load-pressure filter state and signals.

        ``control.schedule = "fixed"``: the hand-set proportional controller of section 5 (gain
        per radian of articulation error inside a tanh, articulation-rate term, command-rate
        feedforward), no pressure terms. ``"tuned"`` (module docstring): a flow gain scheduled over
        engine speed, the feedforward through the metering side's area, high-pass load-pressure
        feedback and the pressure cut-off.
        """
        ctl = p.control
        err = inp.articulation_cmd - phi  # [rad]
        q_full = p.pump.displacement * omega  # [m^3/s] at full displacement
        dp_load = p1 - p2
        if self.schedule == "fixed":
            # the pump fills side B to turn left (rate > 0) and side A to turn right
            fill_area = a2 + (a1 - a2) * jax.nn.sigmoid(-inp.articulation_cmd_rate / 1e-3)
            ff = ctl.feedforward * inp.articulation_cmd_rate * (-dsdphi * fill_area) / q_full
            ff_arg = jnp.arctanh(jnp.clip(ff, -0.95, 0.95))
            rate_err = inp.articulation_cmd_rate - phi_dot  # [rad/s]
            beta_cmd = -ctl.max_swash * jnp.tanh(ctl.gain * err + ctl.rate_gain * rate_err + ff_arg)
            # the filter state follows the load pressure all the same (unused here)
            return beta_cmd, (dp_load - dp_filt) / ctl.pressure_feedback_time, {"swash_cmd_frac": beta_cmd}
        # the side at the higher pressure meters the motion: the pump fills it against an opposing
        # load, or draws from it when the load (or, near no load, the area difference at the
        # low pressure) drives the frame while the other side refills through its check valve
        meter_area = a2 + (a1 - a2) * jax.nn.sigmoid((p1 - p2) / METER_SIDE_ROUNDING)
        ff = ctl.feedforward * inp.articulation_cmd_rate * (-dsdphi * meter_area) / q_full
        ff_arg = jnp.arctanh(jnp.clip(ff, -0.95, 0.95))
        tab = p.control.table
        # flow per radian of error at this engine speed [m^3/s/rad]: a flow gain, so the loop's
        # dynamics do not change with pump speed or pump size (the displacement is flow / q_full)
        speeds = jnp.stack([tab.speed_1, tab.speed_2, tab.speed_3])
        gains = jnp.stack([tab.flow_gain_1, tab.flow_gain_2, tab.flow_gain_3])
        flow_gain = jnp.interp(inp.engine_speed, speeds, gains)
        # high-pass load-pressure feedback: the flow a leakage conductance control.pressure_feedback
        # across the cylinder would take, on the load pressure's change only (a steady load, the
        # tires wound up at a hold, leaves no position error); it damps the oil-column mode
        dp_hp = dp_load - dp_filt
        u = (flow_gain * err + ctl.pressure_feedback * dp_hp) / q_full + ff_arg
        beta_req = -ctl.max_swash * jnp.tanh(u)
        # pressure cut-off: the displacement that fills a side is taken back as that side's pressure,
        # led by its rate, nears control.pressure_limit (zero at the limit, reversing above it),
        # over control.cutoff_band: a smooth min, no switch
        room_a = (ctl.pressure_limit - p1 - ctl.cutoff_lead * dp1) / ctl.cutoff_band
        room_b = (ctl.pressure_limit - p2 - ctl.cutoff_lead * dp2) / ctl.cutoff_band
        eps = CUTOFF_ROUNDING
        beta_cmd = beta_req - spos(beta_req - room_a, eps) + spos(-room_b - beta_req, eps)
        signals = {
            "swash_cmd_frac": beta_cmd,
            "swash_request_frac": beta_req,
            "pressure_feedback_bar": dp_hp / BAR,
        }
        return beta_cmd, (dp_load - dp_filt) / ctl.pressure_feedback_time, signals

    # ------------------------------------------------------------------ interface
    def initial_state(self, p: ParamTree, inp: Inputs, phi0: Real) -> jax.Array:
        lp_ = p.low_pressure
        omega = p.pump.speed_ratio * inp.engine_speed
        q_charge = p.charge_pump.displacement * omega
        p0 = lp_.relief_cracking + q_charge / lp_.relief_gain
        z = jnp.zeros_like(phi0)
        return jnp.stack([p0 + z, p0 + z, p0 + z, z, z, z, z, z, z])

    def evaluate(self, x: jax.Array, phi: jax.Array, phi_dot: jax.Array, inp: Inputs, p: ParamTree) -> Evaluation:
        p1, p2, plp, y, ydot, beta, lift1, lift2, dp_filt = (x[i] for i in range(9))
        fl, cyl = p.fluid, p.cylinder
        K, rho = fl.bulk_modulus, fl.density
        m = cylinder_motion(phi, phi_dot, p, geometry=self.geometry, arrangement=self.arrangement)
        a1, a2, s, dsdphi, sdot, v1, v2, v1dot, v2dot = m
        omega = p.pump.speed_ratio * inp.engine_speed
        num = p.numerics

        # --- swash plate: its rate follows the servovalve spool (eq. 16), its control flow
        beta_dot = y / p.swash.full_stroke_time
        q_ctrl = p.swash.control_volume * sabs(beta_dot, 1e-2) + p.swash.control_leakage

        # --- main pump and lines (eq. 1-4, 11)
        mu = fl.kinematic_viscosity * rho
        r_line = line_resistance(p.lines.length, p.lines.diameter, mu)
        q_pump, dp_port, t_pump, loss_vol, loss_torque = self.pump(beta, omega, p1 - p2, r_line, p)
        loss_line = 2.0 * r_line * q_pump**2

        # --- charge pump and low-pressure relief
        cp = p.charge_pump
        q_cp = cp.displacement * omega - cp.leakage * plp
        t_cp = (
            cp.displacement * plp + cp.displacement * sabs(plp, 1e3) * (1.0 / cp.hm_efficiency - 1.0) + cp.drag_torque
        )
        lpr = p.low_pressure
        q_lp_relief = relief_flow(plp, 0.0, cracking=lpr.relief_cracking, gain=lpr.relief_gain, eps=num.relief_rounding)

        # --- pilot-operated check valves (eq. 12-15)
        cv = p.check_valves
        cone_area = math.pi / 4 * cv.cone_diameter**2
        kw = dict(
            cone_area=cone_area,
            spool_area=cv.pilot_area_ratio * cone_area,
            preload=cone_area * cv.cracking_pressure,
            spring_rate=cone_area * (cv.full_open_pressure - cv.cracking_pressure) / cv.max_lift,
            max_lift=cv.max_lift,
            eps_lift=0.02,
        )
        # the cone follows its force balance with a first-order lag (cone and pilot-spool
        # dynamics, time constant check_valves.response_time): a lift that jumps with pressure
        # would make the valve switch within one step
        tau = cv.response_time
        dlift1 = (pocv_lift(plp, p1, p2, **kw) - lift1) / tau
        dlift2 = (pocv_lift(plp, p2, p1, **kw) - lift2) / tau
        okw = dict(cone_area=cone_area, cd=cv.discharge_coefficient, density=rho, p_transition=num.p_transition)
        q_c1 = pocv_flow(spos(lift1, 1e-6), plp, p1, **okw)
        q_c2 = pocv_flow(spos(lift2, 1e-6), plp, p2, **okw)

        # --- cylinder reliefs (to the LP node), piston leakage
        rv = p.relief
        q_r1 = relief_flow(p1, plp, cracking=rv.cracking, gain=rv.gain, eps=num.relief_rounding)
        q_r2 = relief_flow(p2, plp, cracking=rv.cracking, gain=rv.gain, eps=num.relief_rounding)
        q_leak = cyl.leakage * (p1 - p2)
        cav = dict(vapour_pressure=num.vapour_pressure, gain=num.cavitation_gain, eps=num.relief_rounding)
        q_v1, q_v2, q_vlp = (cavitation_flow(pp, **cav) for pp in (p1, p2, plp))

        # --- pressure build-up (eq. 6-9)
        q1 = q_pump + q_c1 - q_leak - q_r1 + q_v1
        q2 = -q_pump + q_c2 + q_leak - q_r2 + q_v2
        qlp = q_cp - q_lp_relief - q_ctrl - q_c1 - q_c2 + q_r1 + q_r2 + q_vlp
        dp1 = chamber_pressure_rate(p1, v1, v1dot, q1, K)
        dp2 = chamber_pressure_rate(p2, v2, v2dot, q2, K)
        acc = dict(volume=lpr.accumulator_volume, precharge_gauge=lpr.accumulator_precharge)
        dplp = qlp / (lpr.volume / K + accumulator_capacitance(plp, **acc))

        # --- controller (section 5) and swash-plate servo (eq. 16); the pressure terms of the
        # tuned controller read this instant's pressures and their rates, both functions of the
        # state (the pump's flow follows the swash position, not its command: no algebraic loop)
        beta_cmd, dp_filt_dot, ctl_signals = self.controller(
            phi, phi_dot, dsdphi, a1, a2, omega, p1, p2, dp1, dp2, dp_filt, inp, p
        )
        sv = p.servo
        w_sv = 2 * math.pi * sv.natural_frequency
        u_sv = jnp.tanh(sv.loop_gain * (beta_cmd - beta))
        yddot = w_sv**2 * (u_sv - y) - 2.0 * sv.damping * w_sv * ydot

        # --- actuator force, friction (eq. 10), joint torque
        force = cylinder_force(p1, p2, m, p)

        shaft = t_pump * omega + t_cp * omega
        losses = zero_losses(p1)
        losses.update(
            pump_volumetric=loss_vol,
            pump_torque=loss_torque,
            line=loss_line,
            throttling=q_c1 * (plp - p1)
            + q_c2 * (plp - p2)
            + q_leak * (p1 - p2)
            + q_ctrl * plp
            - (q_v1 * p1 + q_v2 * p2 + q_vlp * plp),  # cavitation make-up, see cavitation_flow
            relief=q_r1 * (p1 - plp) + q_r2 * (p2 - plp),
            charge=t_cp * omega - q_cp * plp + q_lp_relief * plp,
            friction=force.friction * sdot,
        )
        stored = stored_energy(p1, v1, K) + stored_energy(p2, v2, K) + stored_energy(plp, lpr.volume, K)
        stored = stored + accumulator_energy(plp, **acc)
        signals = {
            "p_A_bar": p1 / BAR,
            "p_B_bar": p2 / BAR,
            "p_LP_bar": plp / BAR,
            "swash_frac": beta,
            "spool_frac": y,
            "pump_flow_lpm": q_pump * 6e4,
            "actuator_position_m": s,
            "actuator_velocity_m_s": sdot,
            "actuator_force_N": force.hydraulic,
            "peak_pressure_Pa": jnp.maximum(p1, p2),
            "low_pressure_Pa": jnp.minimum(jnp.minimum(p1, p2), plp),
            "check_valve_lift_A_mm": lift1 * 1e3,
            "check_valve_lift_B_mm": lift2 * 1e3,
            "cavitation_flow_lpm": (q_v1 + q_v2 + q_vlp) * 6e4,
        }
        signals.update(ctl_signals)
        dx = jnp.stack([dp1, dp2, dplp, ydot, yddot, beta_dot, dlift1, dlift2, dp_filt_dot])
        return Evaluation(dx, force.joint_torque, shaft, force.power, losses, stored, signals)
