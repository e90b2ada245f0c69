"""Mechanics for cycles that stop and start: 1-DOF at a standstill, 3-DOF when travelling.

The 3-DOF model's linear tires need a rolling speed (slip angle = lateral / longitudinal
velocity); at a standstill the paper's 1-DOF scrub model applies. This model carries the union
of both states, [phi, phi', z, v, r], and blends the two right-hand sides with a weight
w(|u|) that is exactly 0 below 0.3 m/s (1 km/h) and exactly 1 above 0.8 m/s (2.9 km/h), a C1
smoothstep between:

    phi'' = (1 - w) phi''_1dof + w phi''_3dof
    z'    = (1 - w) z'_1dof   - w z |u| / sigma        (wind-up relaxes over sigma = 0.5 m rolled)
    v', r' = w (3-DOF) + (1 - w) (b phi' - v, phi' - r) / 0.1 s

so the state is continuous through a start or a stop, v and r follow the 1-DOF kinematics of a
front frame turning about the joint (rear fixed: r = phi', v = b phi') while stopped, and a
standstill stretch is integrated by exactly the 1-DOF model (tested). Why a blend and not a
single model: the paper's standstill scrub (eq. 17) and its travelling tires (eq. 36-39) are
different laws; the blend band is below walking pace, where the steering energy of a cycle is
small.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..deferred import jax, jnp
from .base import Inputs, Mechanics
from .standstill import Standstill
from .travelling import Travelling

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree

U_LOW, U_HIGH = 0.3, 0.8  # [m/s] blend band
RELAX_LENGTH = 0.5  # [m] tire wind-up relaxation length while rolling
KIN_TIME = 0.1  # [s] v, r follow the standstill kinematics


def travel_weight(speed: Real) -> jax.Array:
    x = jnp.clip((jnp.abs(speed) - U_LOW) / (U_HIGH - U_LOW), 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


class Switching(Mechanics):
    name = "switching"
    state_names = ("phi", "phi_dot", "tire_windup", "lateral_velocity", "yaw_rate")
    state_scale = (0.1, 0.1, 0.01, 0.1, 0.1)

    def __init__(self):
        self.one = Standstill()
        self.three = Travelling()

    def initial_state(self, p: ParamTree, phi0: Real) -> jax.Array:
        z = jnp.zeros_like(phi0)
        return jnp.stack([phi0, z, z, z, z])

    def default_friction(self, p: ParamTree, speed: Real, selector: Real) -> jax.Array:
        """Standstill friction blending to rolling friction with speed (the same weight)."""
        w = travel_weight(speed)
        return (1.0 - w) * p.tires.friction_standstill + w * p.tires.friction_travel

    def derivatives(
        self, x: jax.Array, joint_torque: Real, inp: Inputs, p: ParamTree
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        phi, phid, z, v, r = (x[i] for i in range(5))
        d1, s1 = self.one.derivatives(jnp.stack([phi, phid, z]), joint_torque, inp, p)
        d3, s3 = self.three.derivatives(jnp.stack([phi, phid, v, r]), joint_torque, inp, p)
        return self.blend(x, d1, s1, d3, s3, inp, p)

    @staticmethod
    def blend(
        x: jax.Array,
        d1: jax.Array,
        s1: dict[str, jax.Array],
        d3: jax.Array,
        s3: dict[str, jax.Array],
        inp: Inputs,
        p: ParamTree,
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """The blended derivatives and signals from the 1-DOF (d1, s1) and 3-DOF (d3, s3) ones."""
        phi, phid, z, v, r = (x[i] for i in range(5))
        w = travel_weight(inp.speed)
        b = p.vehicle.b
        phidd = (1.0 - w) * d1[1] + w * d3[1]
        zdot = (1.0 - w) * d1[2] - w * z * jnp.abs(inp.speed) / RELAX_LENGTH
        vdot = w * d3[2] + (1.0 - w) * (b * phid - v) / KIN_TIME
        rdot = w * d3[3] + (1.0 - w) * (phid - r) / KIN_TIME
        signals = dict(s3)
        signals["scrub_torque_Nm"] = (1.0 - w) * s1["scrub_torque_Nm"]
        signals["travel_weight"] = w
        return jnp.stack([phid, phidd, zdot, vdot, rdot]), signals
