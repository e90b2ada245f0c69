"""1-DOF standstill model (paper eq. 17): the front frame turns about the joint, rear fixed.

I_J * phi'' = T_act - T_scrub - (d_AJ + d_tire) * phi'

with I_J = I_f + m_f b^2: the front frame pivots about the joint, so its inertia about the
joint carries the parallel-axis term (eq. 17 prints I_f alone).

Tire scrub: the front tires on the ground resist with up to T_max = N_f * mu * wb/2 (eq. 17).
A plain regularised sign(phi') would let any torque below T_max creep the frame at a small
speed, and a sharp one sticks numerically. The tires wind up elastically before they slide,
so the scrub torque is an elasto-plastic bristle state z [rad] (Dupont et al., IEEE TAC 47,
2002): T_scrub = T_max z/z_max and

    dz/dt = phi' - alpha(z, phi') |phi'| z / z_max

with alpha = 0 while |z| < 0.5 z_max or while unloading (purely elastic: no drift, no creep,
which a Dahl model, alpha = 1, shows under a ringing load), rising smoothly to 1 at z_max when
loading, where z saturates and the frame slides at T_max.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..components.smooth import sabs
from ..deferred import jax, jnp
from .base import Inputs, Mechanics, axle_loads

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree

BREAKAWAY = 0.5  # share of the wind-up below which the tire patch is purely elastic


class Standstill(Mechanics):
    name = "one_dof"
    state_names = ("phi", "phi_dot", "tire_windup")
    state_scale = (0.1, 0.1, 0.01)

    def initial_state(self, p: ParamTree, phi0: Real) -> jax.Array:
        return jnp.stack([phi0, jnp.zeros_like(phi0), jnp.zeros_like(phi0)])

    def default_friction(self, p: ParamTree, speed: Real, selector: Real) -> jax.Array:
        return p.tires.friction_standstill

    def derivatives(
        self, x: jax.Array, joint_torque: Real, inp: Inputs, p: ParamTree
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        phi, phid, z = x[0], x[1], x[2]
        v = p.vehicle
        n_front, _ = axle_loads(p)
        inertia = v.inertia_front + v.mass_front * v.b**2
        t_max = n_front * inp.tire_friction * v.wheelbase / 2.0
        z_max = p.tires.windup_angle
        u = jnp.clip((jnp.abs(z) / z_max - BREAKAWAY) / (1.0 - BREAKAWAY), 0.0, 1.0)
        loading = 0.5 * (1.0 + jnp.tanh(phid * z / (1e-4 * z_max)))
        alpha = loading * u * u * (3.0 - 2.0 * u)
        zdot = phid - alpha * sabs(phid, 1e-5) * z / z_max
        t_scrub = t_max * z / z_max
        damping = p.joint.damping + p.tires.lateral_damping
        phidd = (joint_torque - t_scrub - damping * phid) / inertia
        zero = jnp.zeros_like(phi)
        signals = {
            "scrub_torque_Nm": t_scrub,
            "yaw_rate_deg_s": zero,
            "lateral_velocity_m_s": zero,
            "slip_front_deg": zero,
            "slip_rear_deg": zero,
            "tire_force_front_N": zero,
            "tire_force_rear_N": zero,
        }
        return jnp.stack([phid, phidd, zdot]), signals
