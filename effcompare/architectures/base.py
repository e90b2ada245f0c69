"""The architecture interface.

An architecture declares its state, its parameters (a parameter file), its derivatives and its
power flows. It is built once from a :class:`~effcompare.params.ParamSet` (structural choices and
constant data such as a fitted loss polynomial are fixed then) and evaluated many times, under
jit and vmap, with a :class:`~effcompare.params.ParamTree` of traced sizing parameters.

An architecture is a static argument of the compiled simulation (``solver._compiled``), so it
hashes and compares by what its program holds as constants, never by identity: its class, the
parameter set's choices and files (by content), and the numeric parameters its build read as
Python numbers (:class:`~effcompare.params.BuildView` records them). Two architectures built from
parameter sets that differ only in traced values (a ``--set pump.displacement=...``, a sweep's
chunk, another case of a comparison) are equal and share one compiled program.
"""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING, NamedTuple

from ..deferred import jax, jnp
from ..energy import CATEGORIES
from ..limits import COMMON_LIMITS, TRACKING, Limit, SizingAxis, check
from ..mechanics import Inputs
from ..params import BuildView, ParamSet

if TYPE_CHECKING:
    from ..arrays import Real
    from ..paramtree import ParamTree


class Evaluation(NamedTuple):
    """What an architecture returns at one instant.

    dx : state derivative (SI)
    joint_torque : torque on the articulation joint [N m] (positive turns left)
    shaft_power : mechanical power taken from the engine shaft [W] (returned power < 0)
    actuator_power : power delivered to the joint after actuator friction [W]
    losses : {category: power [W]} for every name in energy.CATEGORIES, each >= 0
    stored_energy : energy stored in the steering system [J] (a function of the state)
    signals : named scalars for the time series and the metrics
    """

    dx: jnp.ndarray
    joint_torque: jnp.ndarray
    shaft_power: jnp.ndarray
    actuator_power: jnp.ndarray
    losses: dict
    stored_energy: jnp.ndarray
    signals: dict


# Signals (``Evaluation.signals``) the core reads by name. Every architecture returns SIGNALS (the
# time series' common columns, cases.TIMESERIES_COMMON); a hydraulic one also HYDRAULIC_SIGNALS
# (cases.TIMESERIES_HYDRAULIC, and the pressures of the summary's peak_pressure_bar and
# min_low_pressure_bar); OPTIONAL_SIGNALS are read where returned (peak_motor_current_A,
# peak_bus_power_W, peak_motor_voltage_V; empty otherwise). ``Architecture.required_signals``.
SIGNALS = ("actuator_position_m", "actuator_velocity_m_s", "actuator_force_N")
HYDRAULIC_SIGNALS = ("p_A_bar", "p_B_bar", "pump_flow_lpm", "peak_pressure_Pa", "low_pressure_Pa")
OPTIONAL_SIGNALS = ("motor_current_A", "bus_power_W", "motor_voltage_V")


def tracking_reasons(metrics: dict, ps: ParamSet) -> list[str]:
    """The articulation requirement every architecture is sized to (``requirement.tracking_max``,
    the shared limit ``limits.TRACKING``)."""
    return check((TRACKING,), metrics, ps)[0]


def zero_losses(like: Real) -> dict[str, jax.Array]:
    z = jnp.zeros_like(like)
    return {c: z for c in CATEGORIES}


class _ArchitectureType(abc.ABCMeta):
    """Builds an architecture from a :class:`~effcompare.params.BuildView` of its parameter set:
    whatever the class's ``__init__`` reads is recorded, and the key is fixed when it returns."""

    def __call__(cls, paramset, *args, **kwargs):
        view = paramset if isinstance(paramset, BuildView) else BuildView(paramset)
        arch = super().__call__(view, *args, **kwargs)
        arch.paramset = view
        arch._structure = (cls, view.freeze())
        return arch


class Architecture(abc.ABC, metaclass=_ArchitectureType):
    """Base class of steering architectures (concrete subclasses are final).

    ``paramset`` is the parameter set it was built from, behind a
    :class:`~effcompare.params.BuildView`: a numeric value read from it in ``__init__`` is a
    constant of the compiled program and part of the architecture's key; ``evaluate`` and
    ``initial_state`` read numeric parameters from the traced ``p`` (a numeric read from
    ``paramset`` while the program is traced raises). Equal architectures (``==``, same hash)
    compile to the same program.
    """

    name: str = ""
    hydraulic: bool = True
    description: str = ""
    state_names: tuple[str, ...] = ()
    state_scale: tuple[float, ...] = ()
    # time-series columns this architecture adds beyond the common ones: {column: signal key}
    extra_columns: dict = {}
    # the adaptive solver's rtol and atol are multiplied by this (an architecture whose energies
    # are more sensitive to its states than their scales say tightens its own error control)
    tolerance_factor: float = 1.0
    # and the rtol alone by this (an architecture whose energies follow a state steeply where it
    # is large: a relief valve's flow against a pressure near its setting)
    rtol_factor: float = 1.0
    # the architecture's own feasibility limits (thresholds from its parameter file); the shared
    # ones (limits.COMMON_LIMITS: articulation requirement, engine full-load torque) come after
    limits: tuple[Limit, ...] = ()
    # the parameters it is sized by (``size``'s default grid; see limits.SizingAxis)
    sizing_axes: tuple[SizingAxis, ...] = ()
    # controller parameters effcompare tune may adjust (paths in the parameter file)
    tunable: tuple[str, ...] = ()
    # the gains of the hand-set controller that ``control.schedule = "fixed"`` selects, where the
    # architecture has that choice (None: ``tunable`` act whatever the schedule; cases.tunable_paths)
    hand_set_gains: tuple[str, ...] | None = None

    def __init__(self, paramset: ParamSet):
        self.paramset = paramset

    @abc.abstractmethod
    def initial_state(self, p: ParamTree, inp: Inputs, phi0: Real) -> jax.Array:
        """State at the start of a cycle (steady standby)."""

    @abc.abstractmethod
    def evaluate(self, x: jax.Array, phi: jax.Array, phi_dot: jax.Array, inp: Inputs, p: ParamTree) -> Evaluation:
        """Derivatives and power flows at one instant."""

    def required_signals(self) -> tuple[str, ...]:
        """The signal keys ``evaluate`` must return: SIGNALS, HYDRAULIC_SIGNALS where ``hydraulic``,
        and the signal of every ``extra_columns`` entry."""
        return (*SIGNALS, *(HYDRAULIC_SIGNALS if self.hydraulic else ()), *self.extra_columns.values())

    @property
    def all_limits(self) -> tuple[Limit, ...]:
        """Every limit a run of this architecture is held to: its own, then the shared ones."""
        return (*self.limits, *COMMON_LIMITS)

    def feasibility(self, metrics: dict, ps: ParamSet) -> list[str]:
        """Reasons this run breaks a limit (empty list if none), from ``all_limits``; a limit
        whose metric ``metrics`` lacks is left out."""
        return check(self.all_limits, metrics, ps)[0]

    # a static argument of jit: hash and compare by the structure of the program (module docstring)
    _structure: tuple  # set when the build returns (_ArchitectureType)

    def __hash__(self):
        return hash(self._structure)

    def __eq__(self, other):
        if not isinstance(other, Architecture):
            return NotImplemented
        return self._structure == other._structure
