"""Smooth stand-ins for sign, abs, max and clip.

Orifice, check-valve and friction laws have kinks (``sign``, ``sqrt|dp|``, ``max(0, .)``).
A linearly implicit integrator needs a Jacobian that exists, and ``jax.grad`` needs one that
is finite, so each kink is rounded over a small, stated width ``eps`` (in the argument's unit).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..deferred import jax, jnp

if TYPE_CHECKING:
    from ..arrays import Real


def sabs(x: Real, eps: Real) -> jax.Array:
    """|x| rounded over ``eps``: sqrt(x^2 + eps^2) - eps (0 at 0, >= 0 everywhere)."""
    return jnp.sqrt(x * x + eps * eps) - eps


def ssign(x: Real, eps: Real) -> jax.Array:
    """sign(x) rounded over ``eps`` (tanh)."""
    return jnp.tanh(x / eps)


def spos(x: Real, eps: Real) -> jax.Array:
    """max(x, 0) rounded over ``eps`` (softplus scaled so spos(x) -> x for x >> eps, >= 0)."""
    return eps * jax.nn.softplus(x / eps)


def sclip01(x: Real, eps: Real) -> jax.Array:
    """clip(x, 0, 1) rounded over ``eps`` at both ends (result in (0, 1))."""
    return spos(x, eps) - spos(x - 1.0, eps)


def turbulent_root(dp: Real, p_transition: Real) -> jax.Array:
    """sign(dp)*sqrt(|dp|) with a laminar (linear) region of width ``p_transition`` [Pa].

    dp / (dp^2 + p_t^2)^(1/4): equal to sign*sqrt|dp| for |dp| >> p_t and linear near 0, with
    a finite slope 1/sqrt(p_t), so an orifice flow has a Jacobian at zero pressure drop.
    """
    return dp / jnp.sqrt(jnp.sqrt(dp * dp + p_transition * p_transition))
