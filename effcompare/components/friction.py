"""Actuator friction (paper eq. 10, Stribeck curve)."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..deferred import jnp
from .smooth import sabs, ssign

if TYPE_CHECKING:
    import jax

    from ..arrays import Real
    from ..paramtree import ParamTree


def stribeck_force(
    velocity: Real,
    *,
    viscous: Real,
    coulomb: Real,
    static_extra: Real,
    stribeck_velocity: Real,
    eps_velocity: Real,
) -> jax.Array:
    """Friction force opposing the rod velocity [N] (positive with positive velocity).

    F = d_v*v + sign(v)*(F_C + F_H*exp(-|v|/v_s)). The printed eq. 10 garbles the dots; the
    exponent's constant is a velocity (tau_H [m/s]). sign() is rounded over ``eps_velocity``
    [m/s]; F*v >= 0 everywhere, so the friction loss is never negative.
    """
    speed = sabs(velocity, eps_velocity)
    return viscous * velocity + ssign(velocity, eps_velocity) * (
        coulomb + static_extra * jnp.exp(-speed / stribeck_velocity)
    )


def actuator_friction(velocity: Real, p: ParamTree) -> jax.Array:
    """Stribeck friction of the steering cylinder from the ``friction`` and ``numerics`` groups [N]."""
    fr = p.friction
    return stribeck_force(
        velocity,
        viscous=fr.viscous,
        coulomb=fr.coulomb,
        static_extra=fr.static_extra,
        stribeck_velocity=fr.stribeck_velocity,
        eps_velocity=p.numerics.friction_velocity,
    )
