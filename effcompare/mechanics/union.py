"""Several mechanics models in one program: each cycle of a batch picks its own.

A comparison runs every architecture on cycles of different mechanics (a standstill cycle on the
1-DOF model, a lane change on the 3-DOF model, a loading cycle on the switching model). One
program per (architecture, mechanics) pair would compile up to three programs per architecture,
and compiling is most of a short comparison's time. ``Union`` carries the union of the models' states and a selector per
cycle (``Inputs.mechanics``, from ``CycleArrays.mechanics``), so that one program per
architecture runs all of its cycles in one vmapped call.

Exactly the selected model: the state is the union layout ``[phi, phi', z, v, r]``; each model
reads its own states from it (one_dof ``[phi, phi', z]``, three_dof ``[phi, phi', v, r]``,
switching all five), its derivatives are written back to the same places and the states it does
not have are held (derivative 0, so their Jacobian rows and columns are those of the identity
and the linear solves leave them at 0). The adaptive step's error norm counts only the selected
model's states (``error_weights``), so the steps are those of the model run alone (tested:
energies and step counts equal to the separate programs). The switching model's blend is
computed from the same 1-DOF and 3-DOF evaluations (``Switching.blend``), so a step evaluates
each of the two laws once whatever the selection.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..deferred import jax, jnp
from .base import Inputs, Mechanics
from .standstill import Standstill
from .switching import Switching
from .travelling import Travelling

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree

UNION_STATES = ("phi", "phi_dot", "tire_windup", "lateral_velocity", "yaw_rate")


class Union(Mechanics):
    """one_dof, three_dof and switching in one state layout; ``inp.mechanics`` selects (0, 1, 2)."""

    name = "union"
    state_names = UNION_STATES
    members = ("one_dof", "three_dof", "switching")

    def __init__(self):
        self.one, self.three, self.switching = Standstill(), Travelling(), Switching()
        self.models = (self.one, self.three, self.switching)  # in the order of ``members``
        self.places = tuple(tuple(UNION_STATES.index(s) for s in m.state_names) for m in self.models)
        scales: dict[str, float] = {}
        for m in self.models:
            for s, v in zip(m.state_names, m.state_scale, strict=True):
                if scales.setdefault(s, v) != v:
                    raise ValueError(f"mechanics {m.name}: state {s} scale {v} differs from {scales[s]}")
        self.state_scale = tuple(scales[s] for s in UNION_STATES)

    def index(self, name: str) -> int:
        """The selector of the model called ``name``."""
        return self.members.index(name)

    def _scatter(self, k, values):
        out = [jnp.zeros_like(values[0])] * len(UNION_STATES)
        for i, v in zip(self.places[k], values, strict=True):
            out[i] = v
        return jnp.stack(out)

    def _pick(self, sel, options):
        """options[sel] (selector traced: every option is computed, one is kept)."""
        out = options[-1]
        for k in range(len(options) - 2, -1, -1):
            out = jnp.where(sel == k, options[k], out)
        return out

    def initial_state(self, p: ParamTree, phi0: Real) -> jax.Array:
        raise TypeError("Union needs the selector: use initial(p, inp)")

    def initial(self, p: ParamTree, inp: Inputs) -> jax.Array:
        states = [self._scatter(k, m.initial_state(p, inp.articulation_cmd)) for k, m in enumerate(self.models)]
        return self._pick(inp.mechanics, states)

    def default_friction(self, p: ParamTree, speed: Real, selector: Real) -> jax.Array:
        return self._pick(selector, [m.default_friction(p, speed, selector) for m in self.models])

    def error_weights(self, inp: Inputs) -> jax.Array:
        masks = [jnp.asarray([1.0 if i in pl else 0.0 for i in range(len(UNION_STATES))]) for pl in self.places]
        return self._pick(inp.mechanics, masks)

    def derivatives(
        self, x: jax.Array, joint_torque: Real, inp: Inputs, p: ParamTree
    ) -> tuple[jax.Array, dict[str, jax.Array]]:
        phi, phid, z, v, r = (x[i] for i in range(5))
        d1, s1 = self.one.derivatives(jnp.stack([phi, phid, z]), joint_torque, inp, p)
        d3, s3 = self.three.derivatives(jnp.stack([phi, phid, v, r]), joint_torque, inp, p)
        ds, ss = self.switching.blend(x, d1, s1, d3, s3, inp, p)
        s1 = {**s1, "travel_weight": jnp.zeros_like(phi)}
        s3 = {**s3, "travel_weight": jnp.ones_like(phi)}
        signals = {k: self._pick(inp.mechanics, [s1[k], s3[k], ss[k]]) for k in ss}
        dx = self._pick(inp.mechanics, [self._scatter(0, list(d1)), self._scatter(1, list(d3)), ds])
        return dx, signals
