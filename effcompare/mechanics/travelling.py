"""3-DOF travelling model (paper section 3.2.2), derived here by Kane's method.

Two rigid sub-frames on a revolute joint, forward speed u of the front frame prescribed
(the drive supplies whatever longitudinal force that takes), linear tires with aligning
moments. Generalised speeds: front lateral velocity v, front yaw rate r, articulation rate
phi'. Vectors are written in the front frame (x forward, y left); the rear frame is turned
by -phi (theta = psi - phi):

    x_r = (cos phi, -sin phi),   y_r = (sin phi, cos phi)
    a_f = (u' - v r, v' + u r)                                   front CG
    a_J = a_f + (b r^2, -b r')                                   joint, b behind the front CG
    a_r = a_J - c theta'' y_r + c theta'^2 x_r                   rear CG, c behind the joint

Partial velocities (v, r, phi'): front CG (y, 0, 0); rear CG (y, -b y - c y_r, c y_r); front
axle (a ahead): (y, a y, 0); rear axle (d behind the rear CG): (y, -b y - (c+d) y_r, (c+d) y_r);
angular velocities: front (0, 1, 0), rear (0, 1, -1). The generalised active forces are

    Q_v   = F_yf + F_yr cos phi
    Q_r   = a F_yf - (b cos phi + c + d) F_yr + M_zf + M_zr
    Q_phi = (c + d) F_yr - M_zr + T_act - d_AJ phi'

which, for small phi, is the paper's virtual work eq. 33. The equations are kept nonlinear in
phi (no small-angle step, unlike eq. 30-31 and 42-44, whose printed forms carry typos); the
mass matrix is taken by forward differentiation of the (linear-in-acceleration) inertia
forces, so it is exact. Check: with very stiff tires, a = d = 0 and phi held, the steady yaw
rate is u sin phi / (b cos phi + c) (tests/mechanics).

Slip angles are exact (atan2 of the axle velocity in its frame); eq. 34-35 are their small-angle
forms (eq. 34 prints a*psi for a*psi'). Tire lateral force is the linear eq. 36-37,
F = -N C_alpha alpha, bounded by the friction limit mu*N as F = -mu N tanh(C_alpha alpha/mu),
which equals eq. 36-37 to within (x - tanh x)/x for x = C_alpha alpha/mu (the lower friction
of rolling tyres that the paper describes acts only through this bound). Aligning moment:
M_z = -trail * F_y with trail = C_Malpha/C_alpha, i.e. eq. 38-39 in the linear range.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..deferred import jax, jnp
from .base import Inputs, Mechanics, axle_loads

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1]


def _rolling(speed):
    return jnp.sqrt(speed * speed + 0.05**2)


def slip_angles(x: jax.Array, u: Real, p: ParamTree) -> tuple[jax.Array, jax.Array]:
    """Front and rear slip angles [rad] (exact; eq. 34-35 are the small-angle forms)."""
    phi, phid, v, r = x[0], x[1], x[2], x[3]
    veh = p.vehicle
    front_lat = v + veh.a * r
    # the rolling direction does not matter for the slip angle (a reversing tire still pushes
    # against its lateral sliding), so |longitudinal speed|, floored smoothly at 5 cm/s so that
    # the angle and its derivatives exist at a standstill (error < 1e-4 above 3.6 km/h)
    alpha_f = jnp.arctan2(front_lat, _rolling(u))
    vj_x, vj_y = u, v - veh.b * r
    theta_d = r - phid
    rear_long = vj_x * jnp.cos(phi) - vj_y * jnp.sin(phi)
    rear_lat = vj_x * jnp.sin(phi) + vj_y * jnp.cos(phi) - (veh.c + veh.d) * theta_d
    alpha_r = jnp.arctan2(rear_lat, _rolling(rear_long))
    return alpha_f, alpha_r


def tire_forces(
    alpha_f: jax.Array, alpha_r: jax.Array, mu: Real, p: ParamTree
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Lateral forces [N] and aligning moments [N m] of the front and rear axles."""
    n_front, n_rear = axle_loads(p)
    t = p.tires
    fyf = -mu * n_front * jnp.tanh(t.cornering_front * alpha_f / mu)
    fyr = -mu * n_rear * jnp.tanh(t.cornering_rear * alpha_r / mu)
    mzf = -(t.aligning_front / t.cornering_front) * fyf
    mzr = -(t.aligning_rear / t.cornering_rear) * fyr
    return fyf, fyr, mzf, mzr


class Travelling(Mechanics):
    name = "three_dof"
    state_names = ("phi", "phi_dot", "lateral_velocity", "yaw_rate")
    state_scale = (0.1, 0.1, 0.1, 0.1)

    def initial_state(self, p: ParamTree, phi0: Real) -> jax.Array:
        z = jnp.zeros_like(phi0)
        return jnp.stack([phi0, z, z, z])

    def default_friction(self, p: ParamTree, speed: Real, selector: Real) -> jax.Array:
        return p.tires.friction_travel

    def _inertia(self, acc, x, u, udot, p):
        phi, phid, v, r = x[0], x[1], x[2], x[3]
        vdot, rdot, phidd = acc[0], acc[1], acc[2]
        veh = p.vehicle
        b, c = veh.b, veh.c
        xr = (jnp.cos(phi), -jnp.sin(phi))
        yr = (jnp.sin(phi), jnp.cos(phi))
        theta_d = r - phid
        theta_dd = rdot - phidd
        af = (udot - v * r, vdot + u * r)
        aj = (af[0] + b * r * r, af[1] - b * rdot)
        ar = (
            aj[0] - c * theta_dd * yr[0] + c * theta_d**2 * xr[0],
            aj[1] - c * theta_dd * yr[1] + c * theta_d**2 * xr[1],
        )
        y = (0.0, 1.0)
        vr_r = (-b * y[0] - c * yr[0], -b * y[1] - c * yr[1])
        vr_p = (c * yr[0], c * yr[1])
        mf, mr, i_f, i_r = veh.mass_front, veh.mass_rear, veh.inertia_front, veh.inertia_rear
        f_v = mf * _dot(af, y) + mr * _dot(ar, y)
        f_r = mr * _dot(ar, vr_r) + i_f * rdot + i_r * theta_dd
        f_p = mr * _dot(ar, vr_p) - i_r * theta_dd
        return jnp.stack([f_v, f_r, f_p])

    def derivatives(
        self, x: jax.Array, joint_torque: Real, inp: Inputs, p: ParamTree
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        phi, phid, v, r = x[0], x[1], x[2], x[3]
        u, udot, mu = inp.speed, inp.acceleration, inp.tire_friction
        veh = p.vehicle
        alpha_f, alpha_r = slip_angles(x, u, p)
        fyf, fyr, mzf, mzr = tire_forces(alpha_f, alpha_r, mu, p)
        q = jnp.stack(
            [
                fyf + fyr * jnp.cos(phi),
                veh.a * fyf - (veh.b * jnp.cos(phi) + veh.c + veh.d) * fyr + mzf + mzr,
                (veh.c + veh.d) * fyr - mzr + joint_torque - p.joint.damping * phid,
            ]
        )
        zero = jnp.zeros(3, dtype=x.dtype)
        h = self._inertia(zero, x, u, udot, p)
        mass = jax.jacfwd(self._inertia, argnums=0)(zero, x, u, udot, p)
        acc = jnp.linalg.solve(mass, q - h)
        signals = {
            "scrub_torque_Nm": jnp.zeros_like(phi),
            "yaw_rate_deg_s": jnp.degrees(r),
            "lateral_velocity_m_s": v,
            "slip_front_deg": jnp.degrees(alpha_f),
            "slip_rear_deg": jnp.degrees(alpha_r),
            "tire_force_front_N": fyf,
            "tire_force_rear_N": fyr,
        }
        return jnp.stack([phid, acc[2], acc[0], acc[1]]), signals
