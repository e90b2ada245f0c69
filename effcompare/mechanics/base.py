"""Interface of a mechanics model."""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING, NamedTuple

from ..deferred import jax, jnp

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree


class Inputs(NamedTuple):
    """Cycle inputs at one instant (SI)."""

    t: jnp.ndarray
    articulation_cmd: jnp.ndarray  # [rad]
    articulation_cmd_rate: jnp.ndarray  # [rad/s]
    speed: jnp.ndarray  # [m/s]
    acceleration: jnp.ndarray  # [m/s^2] the speed's rate over the last 20 ms (lookup.table_rate)
    engine_speed: jnp.ndarray  # [rad/s]
    base_torque: jnp.ndarray  # [N m]
    tire_friction: jnp.ndarray  # [-]
    mechanics: jnp.ndarray | int = 0  # selector of a Union's model (mechanics/union.py); 0 otherwise


class Mechanics(abc.ABC):
    """A loader mechanics model. State layout: ``[phi, phi_dot, ...]`` [rad, rad/s, ...]."""

    name: str
    state_names: tuple[str, ...]
    state_scale: tuple[float, ...]

    @abc.abstractmethod
    def initial_state(self, p: ParamTree, phi0: Real) -> jax.Array: ...

    @abc.abstractmethod
    def derivatives(
        self, x: jax.Array, joint_torque: Real, inp: Inputs, p: ParamTree
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        """State derivative and signals (dict of named scalars) for a joint torque [N m]."""

    @abc.abstractmethod
    def default_friction(self, p: ParamTree, speed: Real, selector: Real) -> jax.Array:
        """Tire friction coefficient where the cycle gives none, at this travel speed [m/s]."""

    def initial(self, p: ParamTree, inp: Inputs) -> jax.Array:
        """Initial state for the cycle's first inputs."""
        return self.initial_state(p, inp.articulation_cmd)

    def error_weights(self, inp: Inputs) -> jax.Array | None:
        """Which states the adaptive step's error norm counts (None: all of them)."""
        return None

    @staticmethod
    def articulation(x: jax.Array) -> tuple[jax.Array, jax.Array]:
        return x[0], x[1]

    # A static argument of the compiled simulation: equal models (same class, same attributes; the
    # parameters are read from the traced p) share one program, whichever object is passed.
    def __eq__(self, other):
        if not isinstance(other, Mechanics):
            return NotImplemented
        return type(self) is type(other) and vars(self) == vars(other)

    def __hash__(self):
        return hash(type(self))


def axle_loads(p: ParamTree) -> tuple[jax.Array, jax.Array]:
    """Static axle normal loads [N] (paper eq. 40-41)."""
    v = p.vehicle
    g = v.gravity
    length = v.a + v.b + v.c + v.d
    n_front = (v.mass_rear * g * v.d + v.mass_front * g * (v.b + v.c + v.d)) / length
    n_rear = (v.mass_front * g * v.a + v.mass_rear * g * (v.a + v.b + v.c)) / length
    return n_front, n_rear
