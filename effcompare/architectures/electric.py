"""Electromechanical steering: engine-driven alternator, bus, inverter, PM motor, gear, ball screw.

The actuator sits where the steering cylinder sits (same mounting, same moment arm: the
``joint.geometry`` choice of the vehicle file gives s(phi) and ds/dphi). A permanent-magnet
motor drives a ball screw through an optional gear; the nut pushes the actuator rod through
an axial compliance (screw shaft, nut, thrust bearings, mounting brackets in series).

Power path, driving::

    engine shaft -> alternator -> bus (V_bus) -> inverter -> motor -> gear -> screw -> nut
                 -> compliance -> actuator rod -> joint

State ``x = [omega_m, delta]``: motor speed [rad/s] and deflection of the compliance [m]
(nut position minus actuator extension). The rotor inertia reflected through the screw is
large (J / L^2 is some 11 t of equivalent mass against the 84 t the frame presents at the rod),
so the motor speed is its own state and the compliance between the nut and the rod is what
lets it differ from the frame's motion (the nut's and rod's own mass is neglected beside
these). Let L = lead / N [m/rad] be the nut travel per motor radian (lead per screw radian,
N the gear ratio), v_n = L omega_m the nut speed and s' = ds/dphi phi' the rod speed:

    F        = k delta + c (v_n - s')                           rod force (positive extends)
    delta'   = v_n - s'
    J omega' = T_em - T_fe - T_fr - T_gear_in                   rotor (incl. gear, screw)
    joint torque = F ds/dphi

Motor (DC-equivalent of the three-phase PM machine: ``i`` is the torque-producing current,
``R`` the resistance that gives the three-phase copper loss as R i^2; the current loop is
taken as ideal and much faster than the mechanics, so the current is not a state and no
inductor energy is stored):

    T_em = k_t i,   P_copper = R i^2,   P_el = T_em omega_m + R i^2
    T_fe = k_h tanh(omega/w_e) + k_e omega   (iron: hysteresis + eddy, P_iron = T_fe omega)
    T_fr = T_c tanh(omega/w_e) + b omega     (bearings, seals: P_friction = T_fr omega)

Gear and screw, each a stage with a forward efficiency (input drives the output) and a
back-driving efficiency (the load drives back): output effort times ratio times h, with

    h = 1 + c(P_out),   c = t ((a + b)/2 + (a - b)/2 t),   t = tanh(P_out / P_eps)
    a = 1/eta_forward - 1,   b = 1 - eta_back

so h = 1/eta_forward when the stage drives its output, h = eta_back when the load drives it,
a smooth blend in between, and the stage loss P_out c(P_out) >= 0 in every quadrant (c has
the sign of P_out). Far from the blend the chain's efficiency is the product of its stages'.
Near zero power the blend acts as a regularised, load-proportional Coulomb friction: at rest
the motor holds F L (between eta_back F L and F L / eta_forward). A ball screw does not
self-lock and no holding brake is modelled, so holding the wound-up tires costs current
(copper and inverter loss) for as long as the hold lasts.

Inverter: P_dc = P_el + P_sb + |i| (V_drop + k_sw V_bus): standby (gate drives, controller),
conduction and switching losses, all taken on the bus side, so the form holds in both power
directions. Bus: stiff at V_bus; its capacitors' energy does not change and is not counted.
The steering's net bus draw is P_bus = P_dc. The alternator cannot motor: it delivers
P_alt = spos(P_bus) (rounded max(P_bus, 0)); a net negative bus (the actuator regenerates more
than the standby takes) goes to a brake resistor (a chopper across the bus), P_brake =
P_alt - P_bus >= 0: our assumption, no other bus load is credited with it. Regenerated power
below that reduces what the alternator draws. Alternator: a marginal efficiency and a no-load
drag torque (fan, bearings, brushes, excitation) on its own shaft, driven at speed_ratio times
the engine speed; it is a steering-only (or up-sized) machine, so its drag is charged to the
steering:

    shaft = T_0 r_a omega_e + P_alt / eta_alt

Loss categories: ``electric`` = alternator + brake resistor + inverter + copper + iron;
``mechanical`` = motor friction + gear + screw + compliance damping. Stored energy: rotor
kinetic 0.5 J omega_m^2 and spring 0.5 k delta^2. Closure, exact at every instant
(tests/architectures/test_electric.py):

    shaft = F s' + electric + mechanical + d/dt(0.5 J omega_m^2 + 0.5 k delta^2)

Controller: the same requirement as the other architectures, followed by a torque-controlled
drive. A joint-torque command from the articulation error and the rate error (the command
rate is the feedforward, the command's change over the last ``control.rate_window`` as in dc_pump;
the articulation rate is measured at the motor, L omega_m / (ds/dphi), i.e. collocated with the
actuator, which damps the rotor-on-compliance mode as well)

    T_joint_cmd = K_p (phi_cmd - phi) + K_d (ff phi_cmd' - L omega_m / (ds/dphi))

becomes a motor torque through the ideal ratio (L / (ds/dphi)) and a current through k_t,
clipped smoothly at the drive's current limit ``limits.motor_current``: i = i_max y /
(1 + |y|^n)^(1/n), y = i_cmd / i_max. The drive's voltage limit is not modelled (the sizing
keeps the back-EMF plus the resistive drop well inside the bus voltage at the cycles' speeds).

Limits (``limits``; the shared tracking and engine limits come after them, since an own limit
is the cause when tracking fails too): the drive not at its current limit (a peak of at least
CURRENT_SATURATED of it: the clip has taken over and the demand exceeded what the drive can
give), the peak bus power within the alternator's rating ``limits.bus_power`` (the model lets
the alternator deliver it; a real bus would sag or the battery would make up the difference),
and the motor's terminal voltage (back-EMF plus resistive drop, the DC-equivalent
``motor_voltage_V``) within VOLTAGE_HEADROOM of the bus voltage: the drive's voltage limit is not
modelled in the dynamics, so a design that needs more is reported infeasible instead. The
sizing axes are the motor's winding (``motor.torque_constant``: too low and the current limit
binds, too high and the voltage) and the screw's lead (``screw.lead``: a short lead spins the
motor fast, a long one needs more torque).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..components.smooth import sabs, spos
from ..deferred import jax, jnp
from ..limits import Limit, SizingAxis
from ..mechanics import Inputs, actuator_kinematics
from .base import Architecture, Evaluation, zero_losses

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree

# share of limits.motor_current at which the drive counts as current-limited: with the clip's
# sharpness n = 16 the current reaches it when the demand is 6 % above the limit
CURRENT_SATURATED = 0.98
# share of the bus voltage the motor's terminal voltage may reach: the inverter's conduction
# drop and modulation headroom (assumption: 5 %)
VOLTAGE_HEADROOM = 0.95


def stage(
    effort_out: Real, ratio: Real, power_out: Real, eta_forward: Real, eta_back: Real, eps: Real
) -> tuple[jax.Array, jax.Array]:
    """A gear or screw stage: input effort [N m] and its loss [W] (>= 0 in every quadrant).

    effort_out : force or torque at the stage output [N or N m]
    ratio : output motion per input radian [m/rad or rad/rad]
    power_out : power the stage delivers at its output [W] (< 0: the load drives back)
    """
    a = 1.0 / eta_forward - 1.0
    b = 1.0 - eta_back
    t = jnp.tanh(power_out / eps)
    c = t * (0.5 * (a + b) + 0.5 * (a - b) * t)
    return effort_out * ratio * (1.0 + c), power_out * c


def smooth_clip(y: Real, sharpness: float) -> jax.Array:
    """y / (1 + |y|^n)^(1/n): linear for |y| << 1, saturating at +-1."""
    return y / (1.0 + jnp.abs(y) ** sharpness) ** (1.0 / sharpness)


class Electric(Architecture):
    name = "electric"
    hydraulic = False
    description = "electromechanical actuator (PM motor, gear, ball screw) fed by an alternator over a low-voltage bus"
    state_names = ("motor_speed", "compliance_deflection")
    state_scale = (100.0, 1e-4)
    extra_columns = {
        "motor_current_A": "motor_current_A",
        "motor_speed_rpm": "motor_speed_rpm",
        "bus_power_W": "bus_power_W",
    }
    limits = (
        Limit(
            name="motor_current",
            metric="peak_motor_current_A",
            threshold=("limits.motor_current",),
            direction="max",
            quantity="peak motor current",
            unit="A",
            what="the drive's current limit",
            share=CURRENT_SATURATED,
            inclusive=True,
            digits=0,
            consequence="(the torque demand exceeded what the drive can deliver)",
        ),
        Limit(
            name="bus_power",
            metric="peak_bus_power_W",
            threshold=("limits.bus_power",),
            direction="max",
            quantity="peak bus power",
            unit="kW",
            what="the alternator's rated output",
            shown=1e-3,
            digits=2,
        ),
        Limit(
            name="motor_voltage",
            metric="peak_motor_voltage_V",
            threshold=("bus.voltage",),
            direction="max",
            quantity="peak motor voltage",
            unit="V",
            what="the voltage the drive can apply",
            share=VOLTAGE_HEADROOM,
            consequence="(back-EMF plus resistive drop: the motor cannot reach the speed the cycle asks at this bus "
                        "voltage)",
        ),
    )
    # the drive's own limits need no controller terms: the current clip at limits.motor_current is
    # in the current command (current_command), the bus voltage bounds the speed
    tunable: tuple[str, ...] = ("control.gain", "control.rate_gain", "control.feedforward")
    sizing_axes = (
        SizingAxis(
            "motor.torque_constant",
            0.5,
            2.0,
            5,
            limits=("motor_current", "motor_voltage"),
            note="the winding: fewer turns need more current for the torque, more turns more voltage for the speed",
        ),
        SizingAxis(
            "screw.lead",
            0.5,
            2.0,
            5,
            limits=("motor_current", "motor_voltage"),
            note="the lead trades motor torque (long lead) against motor speed (short lead)",
        ),
    )

    def __init__(self, paramset):
        super().__init__(paramset)
        self.geometry = paramset.choice("joint.geometry")
        self.sharpness = float(paramset.value("numerics.current_limit_sharpness"))

    # ------------------------------------------------------------------ pieces
    @staticmethod
    def lead_per_motor_rad(p: ParamTree) -> jax.Array:
        """Nut travel per motor radian L [m/rad]."""
        return p.screw.lead / p.gear.ratio

    def current_command(
        self, phi: jax.Array, dsdphi: jax.Array, omega_m: jax.Array, inp: Inputs, p: ParamTree
    ) -> tuple[jax.Array, jax.Array]:
        """Unclipped current command [A] and the clipped current [A]."""
        ctl = p.control
        lm = self.lead_per_motor_rad(p)
        rate_motor = lm * omega_m / dsdphi  # articulation rate measured at the motor [rad/s]
        t_joint = ctl.gain * (inp.articulation_cmd - phi) + ctl.rate_gain * (
            ctl.feedforward * inp.articulation_cmd_rate - rate_motor
        )
        i_cmd = t_joint * lm / dsdphi / p.motor.torque_constant
        i_max = p.limits.motor_current
        return i_cmd, i_max * smooth_clip(i_cmd / i_max, self.sharpness)

    @staticmethod
    def motor(
        i: jax.Array, omega: jax.Array, p: ParamTree
    ) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
        """Electromagnetic torque, drag torques and electric/mechanical losses of the motor."""
        m, num = p.motor, p.numerics
        t_em = m.torque_constant * i
        sgn = jnp.tanh(omega / num.speed_rounding)
        t_fe = m.iron_hysteresis_torque * sgn + m.iron_eddy_coefficient * omega
        t_fr = m.friction_coulomb * sgn + m.friction_viscous * omega
        p_copper = m.resistance * i * i
        return t_em, t_fe, t_fr, p_copper, t_fe * omega, t_fr * omega

    @staticmethod
    def inverter_loss(i: jax.Array, p: ParamTree) -> jax.Array:
        inv = p.inverter
        return inv.standby_power + sabs(i, p.numerics.current_rounding) * (
            inv.conduction_drop + inv.switching_factor * p.bus.voltage
        )

    @staticmethod
    def alternator(p_bus: jax.Array, engine_speed: Real, p: ParamTree) -> tuple[jax.Array, jax.Array, jax.Array]:
        """Alternator electric output, brake-resistor power and mechanical input [W]."""
        alt = p.alternator
        p_alt = spos(p_bus, p.numerics.bus_power_rounding)
        p_brake = p_alt - p_bus  # = eps softplus(-p_bus/eps) >= 0
        shaft = alt.no_load_torque * alt.speed_ratio * engine_speed + p_alt / alt.efficiency
        return p_alt, p_brake, shaft

    # ------------------------------------------------------------------ interface
    def initial_state(self, p: ParamTree, inp: Inputs, phi0: Real) -> jax.Array:
        z = jnp.zeros_like(phi0)
        return jnp.stack([z, z])

    def evaluate(self, x: jax.Array, phi: jax.Array, phi_dot: jax.Array, inp: Inputs, p: ParamTree) -> Evaluation:
        omega, delta = x[0], x[1]
        num = p.numerics
        s, dsdphi = actuator_kinematics(phi, self.geometry, p)
        sdot = dsdphi * phi_dot
        omega_screw = omega / p.gear.ratio
        v_nut = p.screw.lead * omega_screw

        # --- compliance between nut and rod
        cp = p.compliance
        ddelta = v_nut - sdot
        force = cp.stiffness * delta + cp.damping * ddelta

        # --- screw and gear (forward / back-driving)
        t_screw, loss_screw = stage(
            force, p.screw.lead, force * v_nut, p.screw.efficiency_forward, p.screw.efficiency_back, num.power_rounding
        )
        t_gear_in, loss_gear = stage(
            t_screw,
            1.0 / p.gear.ratio,
            t_screw * omega_screw,
            p.gear.efficiency_forward,
            p.gear.efficiency_back,
            num.power_rounding,
        )

        # --- controller and motor
        i_cmd, i = self.current_command(phi, dsdphi, omega, inp, p)
        t_em, t_fe, t_fr, p_copper, p_iron, p_friction = self.motor(i, omega, p)
        domega = (t_em - t_fe - t_fr - t_gear_in) / p.motor.rotor_inertia
        p_motor_el = t_em * omega + p_copper

        # --- inverter, bus, alternator
        p_inverter = self.inverter_loss(i, p)
        p_bus = p_motor_el + p_inverter
        p_alt, p_brake, shaft = self.alternator(p_bus, inp.engine_speed, p)
        loss_alternator = shaft - p_alt

        losses = zero_losses(omega)
        losses.update(
            electric=loss_alternator + p_brake + p_inverter + p_copper + p_iron,
            mechanical=p_friction + loss_gear + loss_screw + cp.damping * ddelta * ddelta,
        )
        stored = 0.5 * p.motor.rotor_inertia * omega * omega + 0.5 * cp.stiffness * delta * delta
        signals = {
            "motor_current_A": i,
            "motor_current_cmd_A": i_cmd,
            "motor_speed_rpm": omega * 30.0 / math.pi,
            "motor_torque_Nm": t_em,
            "motor_voltage_V": p.motor.torque_constant * omega + p.motor.resistance * i,
            "bus_power_W": p_bus,
            "bus_current_A": p_bus / p.bus.voltage,
            "alternator_power_W": p_alt,
            "brake_resistor_W": p_brake,
            "actuator_position_m": s,
            "actuator_velocity_m_s": sdot,
            "actuator_force_N": force,
            "nut_velocity_m_s": v_nut,
            "compliance_deflection_mm": delta * 1e3,
            "loss_alternator_W": loss_alternator,
            "loss_inverter_W": p_inverter,
            "loss_copper_W": p_copper,
            "loss_iron_W": p_iron,
        }
        dx = jnp.stack([domega, ddelta])
        return Evaluation(dx, force * dsdphi, shaft, force * sdot, losses, stored, signals)
