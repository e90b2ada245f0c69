"""Hydraulic component laws (pure functions, SI: Pa, m^3/s, m, N).

Each returns flows with a stated positive direction; the caller books the loss
``Q * dp`` (>= 0 for every passive element, since the flow follows the pressure drop).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..deferred import jnp
from .smooth import sclip01, spos, turbulent_root

if TYPE_CHECKING:
    import jax

    from ..arrays import Real



def orifice_flow(
    area: Real, dp: Real, *, cd: Real, density: Real, p_transition: Real
) -> jax.Array:
    """Sharp-edged orifice Q = cd*A*sqrt(2|dp|/rho)*sign(dp) [m^3/s], laminar near dp = 0."""
    return cd * area * math.sqrt(2.0) / jnp.sqrt(density) * turbulent_root(dp, p_transition)


def relief_flow(
    p_in: Real, p_out: Real, *, cracking: Real, gain: Real, eps: Real
) -> jax.Array:
    """Direct-acting relief valve: Q = gain * max(p_in - p_out - cracking, 0) [m^3/s].

    ``gain`` [m^3/(s Pa)] is the pressure-override slope (rated flow / override); the corner
    at cracking is rounded over ``eps`` [Pa]. Flow is from ``p_in`` to ``p_out``.
    """
    return gain * spos(p_in - p_out - cracking, eps)


def line_resistance(length: Real, diameter: Real, dynamic_viscosity: Real) -> Real:
    """Laminar (Hagen-Poiseuille) resistance of a hose, paper eq. 11 [Pa s/m^3].

    dp = 8*mu*l*v/R^2 with v the mean velocity (the paper prints the kinematic-viscosity symbol
    for it): dp = 8*mu*l/(A*R^2) * Q = 8*mu*l/(pi*R^4) * Q.
    """
    r = 0.5 * diameter
    return 8.0 * dynamic_viscosity * length / (math.pi * r**4)


def pocv_lift(
    p_lp: Real,
    p_cyl: Real,
    p_pilot: Real,
    *,
    cone_area: Real,
    spool_area: Real,
    preload: Real,
    spring_rate: Real,
    max_lift: Real,
    eps_lift: Real,
) -> jax.Array:
    """Pilot-operated check valve cone lift y_c [m] from the force balance (paper eq. 12-13).

    The check opens towards the cylinder when ``A_c (p_LP - p_cyl)`` beats the spring
    (normal flow, eq. 12); the pilot piston, fed from the opposite cylinder side, pushes it open
    with ``A_sp (p_pilot - p_LP)`` (reverse flow, eq. 13). A pilot piston pushes but cannot
    pull, so its force is max(0, .). The lift is bounded to [0, max_lift] (seat and stop).
    """
    pilot = spool_area * spos(p_pilot - p_lp, 1e4)
    force = cone_area * (p_lp - p_cyl) + pilot - preload
    return max_lift * sclip01(force / (spring_rate * max_lift), eps_lift)


def pocv_flow(
    lift: Real,
    p_lp: Real,
    p_cyl: Real,
    *,
    cone_area: Real,
    cd: Real,
    density: Real,
    p_transition: Real,
) -> jax.Array:
    """POCV flow from the low-pressure node into the cylinder side [m^3/s] (paper eq. 14-15).

    Seat flow area = circumference * lift = pi*d_c*y_c; with A_c = pi*d_c^2/4 this is
    2*sqrt(pi*A_c)*y_c, which is what eq. 14 prints. Negative = reverse flow to the LP side.
    """
    seat_area = 2.0 * jnp.sqrt(math.pi * cone_area) * lift
    return orifice_flow(seat_area, p_lp - p_cyl, cd=cd, density=density, p_transition=p_transition)


def chamber_pressure_rate(
    p: Real, volume: Real, volume_rate: Real, q_in: Real, bulk_modulus: Real
) -> Real:
    """dp/dt of a pressure node (paper eq. 6-9), in the energy-consistent form.

    dp/dt = K/V * (Q_in - (1 + p/(2K)) * dV/dt).

    The paper's dp/dt = K/V (Q_in - dV/dt) has no exact storage function: with flow power
    p*Q and boundary work p*dV/dt, the energy E = V p^2/(2K) misses the term p^2/(2K) dV/dt,
    0.4 % of the actuator work at 150 bar, almost the whole 0.5 % balance tolerance. The factor
    (1 + p/2K) (< 1.006 below 220 bar, the same order as the pressure dependence of K that both
    forms neglect) makes E = V p^2/(2K) exact, so the energy balance checks the integration
    alone. See ``stored_energy``.
    """
    return bulk_modulus / volume * (q_in - (1.0 + p / (2.0 * bulk_modulus)) * volume_rate)


def stored_energy(p: Real, volume: Real, bulk_modulus: Real) -> Real:
    """Compression energy of a node, V p^2 / (2K) [J]."""
    return volume * p * p / (2.0 * bulk_modulus)


def cavitation_flow(p: Real, *, vapour_pressure: Real, gain: Real, eps: Real) -> jax.Array:
    """Make-up flow [m^3/s] that keeps a node from falling below vapour pressure.

    A chamber pulled below its vapour pressure fills with vapour and released air; the model
    treats that volume as fluid drawn from tank at the vapour pressure (as an anti-cavitation
    check valve would), Q = gain * max(p_vap - p, 0). The power it carries into the node,
    p*Q, is negative there; the tool books -p*Q >= 0 as a loss, so the balance stays exact.
    """
    return gain * spos(vapour_pressure - p, eps)
