"""Gas-charged accumulator on a pressure node (isothermal gas, smooth at the precharge).

Oil volume in the accumulator V_oil = V0 (1 - p0/q) with absolute pressures and
q = p0 + max(p_abs - p0, 0) (rounded over ``eps``): empty below the precharge. The energy it
holds, measured like every flow power in this tool against tank (gauge) pressure, is

    E = int p_gauge dV_oil = V0 p0 [ln(q/p0) + p_atm/q - p_atm/p0]

and its capacitance is defined as C = (dE/dp) / p_gauge, so that a node with flow Q has
dE/dt = p_gauge Q exactly: the energy balance stays exact with the accumulator in the node.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..deferred import jax, jnp
from .smooth import spos

if TYPE_CHECKING:
    from ..arrays import Real

P_ATM = 1.01325e5


def accumulator_energy(
    p_gauge: Real, *, volume: Real, precharge_gauge: Real, eps: float = 2e4
) -> jax.Array:
    p0 = precharge_gauge + P_ATM
    q = p0 + spos(p_gauge + P_ATM - p0, eps)
    return volume * p0 * (jnp.log(q / p0) + P_ATM / q - P_ATM / p0)


def accumulator_capacitance(
    p_gauge: Real, *, volume: Real, precharge_gauge: Real, eps: float = 2e4
) -> jax.Array:
    """dV_oil/dp [m^3/Pa], consistent with :func:`accumulator_energy`."""
    de = jax.grad(lambda x: accumulator_energy(x, volume=volume, precharge_gauge=precharge_gauge, eps=eps))
    dedp = jnp.vectorize(de)(p_gauge)
    safe = jnp.where(p_gauge > 1e3, p_gauge, 1e3)
    return jnp.where(p_gauge > 1e3, dedp / safe, 0.0)
