"""Solver settings: the integrator, its tolerances and what a run records.

``SolverOptions`` is a static argument of the compiled simulation (``solver._compiled``), less
the adaptive tolerances, step limits and row and sample landings (``TRACED``), which the program
takes as an argument: two runs whose options differ only in those share a program. The
integrator they configure: effcompare/integrator.py and docs/solver.md.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from .paramtree import ParamTree

LANES_MIN_BATCH = 128  # linear_solver="auto": the batch-vectorised elimination from this many variants (below,
# its ~8 s longer compile costs more than it saves: ~10 ms per variant on static_loading)



# the adaptive settings a compiled program takes as a traced argument, not as a constant
# (``SolverOptions.program_options``): tolerances, step limits and the row and sample landings
# change no shape of the program (``land_on_rows`` as a number: -1 automatic, 1 on the rows, 0
# across them; the automatic choice is traced anyway where the architecture has a
# ``control.rate_window``; ``land_on_samples`` 1 or 0, a run with time series lands on its samples
# whatever it says)
TRACED = ("rtol", "atol", "dt", "dt_min", "max_step", "max_steps_per_sample", "land_on_rows", "land_on_samples")


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """Solver settings (static under jit, except the adaptive ``TRACED`` values).

    ``method="adaptive"`` (default): RODAS4 (``scheme``) with its embedded third-order solution
    as the error estimate and step-size control on the scaled state (``rtol``, ``atol``), steps at
    most ``max_step`` long, landing on each cycle row where the command rate jumps there
    (``land_on_rows``) and, with time series or ``land_on_samples``, on each output sample.
    ``method="fixed"``: ROS2 at the fixed step ``dt`` (a smooth function of the
    parameters: the gradient-based refinement uses it).
    """

    dt: float = 5e-4  # [s] fixed: the step; adaptive: the first step
    output_interval: float = 0.01  # [s] time-series sample spacing (>= 100 samples per s)
    record: bool = True  # False: no time series, scalars only (sweeps)
    method: str = "adaptive"  # "adaptive" | "fixed"
    rtol: float = 1e-3  # adaptive: relative tolerance on every scaled state
    atol: float = 1e-3  # adaptive: absolute tolerance on the scaled state (x / state_scale)
    dt_min: float = 1e-7  # [s] adaptive: a step this small is accepted whatever its error
    max_steps_per_sample: int = 4000  # adaptive: more than this in one output interval fails the run
    # adaptive: "lanes" (effcompare/linalg.py: vectorised over the batch, 1.3x faster at N >= 256,
    # compiles ~8 s longer), "lapack" (jax.scipy.linalg), or "auto": lanes from LANES_MIN_BATCH
    # variants up (sweeps), lapack below (a comparison's few cases, where compiling dominates)
    linear_solver: str = "auto"
    # adaptive: "rodas4" (order 4: 2-4x fewer attempts than ROS2 at the same rtol and atol and
    # 0.001-0.03 % energy errors where ROS2 has 0.003-0.32 %), "ros2", or "rodas3" (order 3; on
    # small states, spool and swash near zero, its error estimate lets through 0.5-1 % energy
    # errors: static_loading's first second; short_loading 0.7 %). docs/solver.md. The fixed step
    # is always ROS2.
    scheme: str = "rodas4"
    # adaptive: the longest step [s] (module docstring, "Step size"). Where the steps cross the
    # cycle rows (dc_pump, electric) they grow to the cap in the holds and straight ramps (dc_pump
    # static_loading: 646 attempts with a 20 ms cap; at 0.1 s the lane change's small net actuator
    # work came out 1.1 % off). It also
    # bounds what a step can pass over unseen: RODAS4's stages sit at 0, 0.21, 0.39, 0.63 and 1 of
    # the step, so a cycle feature much shorter than a third of ``max_step`` (a 15 ms pulse) in an
    # otherwise quiet stretch of a cycle whose rows are crossed can fall between them
    max_step: float = 0.05
    # adaptive: steps land on every output sample too, as a recorded run's do (always with time
    # series). False (sweeps): a sweep's row differs from a recorded run of the same design at the
    # error control's level (each energy category within 0.2 % of the shaft energy), and a batch's
    # variant from the same variant run alone too: a rounding difference that flips one accept
    # decision sends the rest of the cycle along other steps
    land_on_samples: bool = False
    # adaptive: steps land on every cycle row (True), cross them under error control like any
    # other point (False), or None (auto): land where the architecture's command rate is the
    # table's staircase slope, which jumps at every row (no ``control.rate_window``, as
    # valve_hydrostatic, or a window of 0: decided per variant), cross them where it is
    # continuous (dc_pump, electric: 3.2x fewer attempts on static_loading at the same accuracy)
    land_on_rows: bool | None = None
    # the Jacobian by forward mode with one tangent per colour of its structural pattern
    # (effcompare/sparsity.py: columns that share no row share a tangent; dc_pump 10 tangents
    # of 12, valve_hydrostatic 7, electric 5 of 6) or, False, one per column (``jax.jacfwd``). The
    # same Jacobian to rounding
    sparse_jacobian: bool = True

    def __post_init__(self):
        if self.method not in ("adaptive", "fixed"):
            raise ValueError(f"solver method must be 'adaptive' or 'fixed', not {self.method!r}")
        if self.linear_solver not in ("auto", "lanes", "lapack"):
            raise ValueError(f"linear solver must be 'auto', 'lanes' or 'lapack', not {self.linear_solver!r}")
        if self.scheme not in ("rodas3", "rodas4", "ros2"):
            raise ValueError(f"solver scheme must be 'ros2', 'rodas3' or 'rodas4', not {self.scheme!r}")
        if not self.max_step > 0.0:
            raise ValueError(f"solver max_step must be positive, not {self.max_step!r}")

    def lands_on_rows(self, params: ParamTree, mode: jax.Array | None = None) -> bool | jax.Array:
        """Whether adaptive steps land on the cycle rows for these parameters (``land_on_rows``).

        Automatic (None): where the command rate is the table's staircase slope, i.e. without a
        ``control.rate_window`` or with a window of 0. A bool, except for a traced window (inside
        a jitted run), where it is that variant's traced boolean. ``mode``: the setting as a
        compiled program takes it (``traced_values``: negative automatic, else on the rows where
        > 0.5) in place of ``land_on_rows``: a traced boolean."""
        if mode is not None:
            return jnp.where(mode < 0.0, dataclasses.replace(self, land_on_rows=None).lands_on_rows(params),
                             mode > 0.5)
        if self.land_on_rows is not None:
            return bool(self.land_on_rows)
        if "control.rate_window" not in params:
            return True
        window = params["control.rate_window"]
        if isinstance(window, jax.core.Tracer):
            return jnp.logical_not(window > 0.0)
        return bool(np.all(np.asarray(window) <= 0.0))

    def program_options(self) -> SolverOptions:
        """These options as the static key of a compiled program: an adaptive run takes its
        tolerances, step limits and row and sample landings (``TRACED``) as an argument of the
        program (``traced_values``), so runs that differ only in them share one program; a
        fixed-step run's step sets the program's step count and stays static."""
        if self.method != "adaptive":
            return self
        return dataclasses.replace(self, rtol=1.0, atol=1.0, dt=1.0, dt_min=1.0, max_step=1.0, max_steps_per_sample=1,
                                   land_on_rows=None, land_on_samples=False)

    def traced_values(self) -> np.ndarray:
        """The values of ``TRACED`` as the program's argument (float64, in that order;
        ``land_on_rows``: -1 for None, else 1 or 0; ``land_on_samples``: 1 or 0)."""

        def value(v):
            return -1.0 if v is None else float(v)

        return np.array([value(getattr(self, k)) for k in TRACED], dtype=np.float64)

    def for_batch(self, n: int) -> SolverOptions:
        """These options with ``linear_solver="auto"`` resolved for a batch of ``n`` variants."""
        if self.linear_solver != "auto":
            return self
        return dataclasses.replace(self, linear_solver="lanes" if n >= LANES_MIN_BATCH else "lapack")

    def grid(self, duration: float) -> tuple[int, int, float]:
        """(samples, steps per sample, step) covering ``duration`` exactly (adaptive: per = 1)."""
        n_out = max(1, int(math.ceil(duration / self.output_interval - 1e-9)))
        if self.method == "adaptive":
            return n_out, 1, duration / n_out
        per = max(1, int(math.ceil(duration / n_out / self.dt - 1e-9)))
        return n_out, per, duration / (n_out * per)

    def describe(self) -> dict:
        if self.method == "adaptive":
            return {
                "method": {
                    "rodas4": "RODAS4 (6-stage, order 4, L-stable, stiffly accurate Rosenbrock method), adaptive "
                    "step: error estimate against the embedded third-order solution",
                    "rodas3": "RODAS3 (4-stage, order 3, L-stable, stiffly accurate Rosenbrock method), adaptive "
                    "step: error estimate against the embedded second-order solution",
                    "ros2": "ROS2 (2-stage L-stable linearly implicit Rosenbrock method), adaptive step: error "
                    "estimate against the embedded first-order solution",
                }[self.scheme]
                + (
                    ", steps land on every output sample"
                    if self.record or self.land_on_samples
                    else ", steps land on no output sample (no time series)"
                )
                + (
                    {
                        True: " and on every cycle row",
                        False: ", cycle rows crossed under error control",
                        None: ", on the cycle rows where the command rate jumps there (no control.rate_window, "
                        "or a window of 0), crossing them under error control where it is continuous",
                    }[self.land_on_rows]
                ),
                "max_step_s": self.max_step,
                "rtol": self.rtol,
                "atol_scaled_state": self.atol,
                "first_step_s": self.dt,
                "min_step_s": self.dt_min,
                "jacobian": "exact, forward mode, "
                + (
                    "one tangent per colour of its structural sparsity pattern"
                    if self.sparse_jacobian
                    else "one tangent per state and one for time"
                ),
                "output_interval_s": self.output_interval,
                "linear_solver": {
                    "auto": "auto: elimination vectorised over the batch (backward-error-checked) from "
                    f"{LANES_MIN_BATCH} variants, LAPACK's pivoted LU below",
                    "lanes": "elimination vectorised over the batch, backward-error-checked (effcompare/linalg.py)",
                    "lapack": "LAPACK's partially pivoted LU (jax.scipy.linalg)",
                }[self.linear_solver],
            }
        return {
            "method": "ROS2 (2-stage L-stable linearly implicit Rosenbrock W-method), fixed step",
            "step_s": self.dt,
            "output_interval_s": self.output_interval,
        }
