"""Actuator geometry: articulation angle -> actuator extension and its derivative.

Sign convention (paper, results contract): articulation positive = to the left; the actuator's
piston side (A) faces the rear and a positive articulation is made by rod-side pressure, i.e.
the actuator retracts. ``s`` is the extension from mid-stroke [m] (positive extends; the paper's
x is -s), ``ds/dphi`` [m/rad] is negative, and the joint torque is ``F * ds/dphi``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..deferred import jax, jnp

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree

GEOMETRIES = ("constant_arm", "mounting_points")


def actuator_kinematics(phi: Real, geometry: str, p: ParamTree) -> tuple[jax.Array, jax.Array]:
    """Return (s, ds/dphi) for the articulation angle ``phi`` [rad]."""
    if geometry == "constant_arm":
        arm = p.joint.arm
        return -arm * phi, -arm * jnp.ones_like(phi)
    if geometry == "mounting_points":
        j = p.joint

        def length(angle):
            # rear mount fixed in the rear frame; front mount turns with the front frame by +angle
            xf = j.mount_front_x * jnp.cos(angle) - j.mount_front_y * jnp.sin(angle)
            yf = j.mount_front_x * jnp.sin(angle) + j.mount_front_y * jnp.cos(angle)
            return jnp.sqrt((xf - j.mount_rear_x) ** 2 + (yf - j.mount_rear_y) ** 2)

        length0 = length(jnp.zeros_like(phi))
        s, dsdphi = jax.jvp(length, (phi,), (jnp.ones_like(phi),))
        return s - length0, dsdphi
    raise ValueError(f"unknown actuator geometry {geometry!r}; known: {GEOMETRIES}")
