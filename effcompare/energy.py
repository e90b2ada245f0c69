"""Loss categories and the energy balance.

Every watt the engine shaft delivers to the steering system ends up in the actuator (work on
the articulation joint, after actuator friction), in one of the named losses, or in energy
stored in the steering system (fluid compression, accumulators, capacitors):

    shaft_energy = actuator_work + sum(losses) + stored_energy_change + residual

Architectures return instantaneous powers for each term; the simulator integrates them inside
the step (never from decimated output), and the residual measures integration error alone,
because each architecture's powers close exactly at every instant (see the architecture tests).
"""

from __future__ import annotations

from collections.abc import Iterable

CATEGORIES = (
    "pump_volumetric",
    "pump_torque",
    "throttling",
    "relief",
    "charge",
    "line",
    "friction",
    "electric",
    "mechanical",
)

LOSS_COLUMNS = tuple(f"loss_{c}_J" for c in CATEGORIES)

# A run whose residual exceeds this share of its shaft energy is not reported as ok.
BALANCE_TOLERANCE = 0.001


def balance_residual(shaft: float, actuator: float, losses: Iterable[float], stored_change: float) -> float:
    """shaft - actuator - sum(losses) - stored_change [J]."""
    return shaft - actuator - sum(losses) - stored_change


def balance_ok(shaft: float, residual: float, *, tolerance: float = BALANCE_TOLERANCE, floor: float = 1.0) -> bool:
    """True when |residual| <= tolerance * max(|shaft|, floor) [J].

    ``floor`` [J] keeps a near-zero shaft energy (a zero-demand electric run) from turning
    rounding into a failed balance.
    """
    return abs(residual) <= tolerance * max(abs(shaft), floor)
