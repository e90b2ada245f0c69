"""Valve and fixed-pump laws of valve-controlled steering (pure functions, SI: Pa, m^3/s, m, rad).

Each flow has a stated positive direction; the caller books the loss ``Q * dp`` (>= 0 for every
passive element, since the flow follows the pressure drop), as in :mod:`.hydraulics`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from ..deferred import jnp
from .smooth import sabs, sclip01

if TYPE_CHECKING:
    import jax

    from ..arrays import Real



def orifice_line_flow(
    area: Real,
    dp: Real,
    *,
    resistance: Real,
    cd: Real,
    density: Real,
    p_transition: Real,
) -> jax.Array:
    """Flow [m^3/s] through a sharp-edged orifice in series with a laminar hose.

    The pressure difference ``dp`` [Pa] splits into the orifice's ``Q|Q|/k^2`` (k = cd A
    sqrt(2/rho)) and the hose's ``R Q`` (``resistance`` R [Pa s/m^3], see
    :func:`~.hydraulics.line_resistance`). The quadratic has the closed-form root

        Q = 2 k dp / (R k + sqrt(R^2 k^2 + 4 |dp|))

    so no algebraic loop or extra node is needed. ``|dp|`` is rounded to sqrt(dp^2 + p_t^2)
    (``p_transition`` [Pa]): with R = 0 this is exactly the laminar-near-zero orifice law of
    :func:`~.hydraulics.orifice_flow`. The hose takes ``R Q^2`` and the orifice the rest,
    ``Q (dp - R Q)``; both are >= 0 because |R Q| <= |dp| (2 R k <= R k + sqrt(...)). The form
    is finite at ``area = 0`` (Q = 0).
    """
    k = cd * area * math.sqrt(2.0) / jnp.sqrt(density)
    s = jnp.sqrt(dp * dp + p_transition * p_transition)
    rk = resistance * k
    return 2.0 * k * dp / (rk + jnp.sqrt(rk * rk + 4.0 * s))


def opening(deflection: Real, *, open_at: Real, full_at: Real, eps: float = 0.02) -> jax.Array:
    """Share of a metering edge's area open at ``deflection`` [rad], in (0, 1).

    Closed (overlap) up to ``open_at``, linear to fully open at ``full_at``, rounded at both
    corners over ``eps`` of the opening range. A negative deflection keeps it closed: the caller
    passes +theta or -theta for the edges of each steering direction.
    """
    return sclip01((deflection - open_at) / (full_at - open_at), eps)


def spool_area(
    area_max: Real, deflection: Real, *, open_at: Real, full_at: Real, eps: float = 0.02
) -> jax.Array:
    """Metering area [m^2] of an edge that opens with ``deflection`` [rad]."""
    return area_max * opening(deflection, open_at=open_at, full_at=full_at, eps=eps)


def priority_spool_target(
    p_cf: Real, p_ls: Real, *, spring_pressure: Real, stroke_pressure: Real, eps: float = 0.02
) -> jax.Array:
    """Force-balance position of a priority valve spool, 0 (CF open, EF shut) to 1 (EF open).

    The control-flow pressure ``p_cf`` [Pa] pushes the spool against the spring and the
    load-sensing pressure ``p_ls`` [Pa]; it starts to move at ``p_cf - p_ls = spring_pressure``
    (spring preload over the spool area) and reaches full stroke ``stroke_pressure`` [Pa] higher
    (spring rate times stroke over the area). Rounded over ``eps`` of the stroke at both ends.
    """
    return sclip01((p_cf - p_ls - spring_pressure) / stroke_pressure, eps)


def gear_pump(
    p_out: Real,
    p_in: Real,
    omega: Real,
    *,
    displacement: Real,
    slip: Real,
    coulomb: Real,
    viscous: Real,
    drag_torque: Real,
    dynamic_viscosity: Real,
) -> tuple[Real, Real, Real, Real]:
    """Fixed-displacement gear pump, Wilson-type losses (McCandlish-Dorey form).

    Parameters
    ----------
    p_out, p_in : array [Pa]
        Outlet and inlet (tank) pressure.
    omega : array [rad/s]
        Shaft speed, >= 0 (the engine only turns one way).
    displacement : [m^3/rad]
        Geometric displacement D per RADIAN (files give cm^3/rev).
    slip : [-]
        Wilson slip coefficient C_s: leakage ``Q_L = C_s D dp / mu`` (from outlet to inlet).
    coulomb : [-]
        Pressure-proportional friction C_f: torque ``C_f D |dp|``.
    viscous : [-]
        Viscous drag C_v: torque ``C_v mu D omega``.
    drag_torque : [N m]
        Constant drag (shaft seal, bearings).
    dynamic_viscosity : [Pa s]

    Returns
    -------
    q : delivered flow [m^3/s] = D omega - Q_L
    torque : shaft torque [N m] = D dp + T_loss
    loss_volumetric : Q_L dp [W], >= 0
    loss_torque : T_loss omega [W], >= 0
    """
    dp = p_out - p_in
    q_leak = slip * displacement * dp / dynamic_viscosity
    t_loss = coulomb * displacement * sabs(dp, 1e4) + viscous * dynamic_viscosity * displacement * omega + drag_torque
    q = displacement * omega - q_leak
    torque = displacement * dp + t_loss
    return q, torque, q_leak * dp, t_loss * omega


def soft_limit(u: Real, limit: Real) -> jax.Array:
    """``u`` limited to ``|u| <= limit`` smoothly: u / (1 + (u/limit)^4)^(1/4).

    Within 3 % of ``u`` up to half the limit (unlike tanh, which is 8 % low there), so a
    limit set well above the demand leaves the demand alone.
    """
    r = u / limit
    return u / jnp.sqrt(jnp.sqrt(1.0 + r**4))
