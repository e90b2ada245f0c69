"""The one pure simulation entry point.

``simulate(arch, mechanics, options, n_out, per, params, cycle) -> dict of arrays`` is a pure
function of traced arrays: every numeric parameter is a leaf of ``params``, so ``jax.vmap`` runs a
batch of design variants through the same compiled code (``run(..., batched=True)``).

Integrator (docs/solver.md has the measurements behind each choice). The default is RODAS4 of
Hairer and Wanner (Solving ODEs II, 2nd ed. 1996, sec. IV.7; KPP's coefficients): six stages,
order 4, L-stable and stiffly accurate, its embedded third-order solution giving the error
estimate (``rodas4_step``). Per step: one exact Jacobian, one LU, six solves and five more
evaluations of f (in a ``lax.scan``, so that the program holds the model once). ``scheme="ros2"``
is the two-stage, second-order, L-stable Rosenbrock W-method of Verwer, Spee, Blom and
Hundsdorfer (SIAM J. Sci. Comput. 20, 1999), and always the fixed step (``method="fixed"``,
whose result is a smooth function of the parameters: ``size --refine`` differentiates it);
``scheme="rodas3"`` is the order-3 method of Sandu et al. (Atmos. Environ. 31, 1997), whose error
estimate lets small states (spool and swash near zero) through: not the default.

Why Rosenbrock methods: the hydraulic nodes are stiff (check valves open on a 0.1 bar laminar band
give eigenvalues near -1e5 1/s against a 5 Hz oil-column mode and an 80 Hz servovalve), so an
explicit method would need steps below 1e-5 s. These methods are L-stable and need no Newton
iteration: one LU of an n x n matrix per step and a fixed number of solves, a fixed cost that
vectorises under vmap with no per-variant branching. The Jacobian is exact (forward mode, one
tangent per colour of its structural pattern: ``effcompare/sparsity.py``); the states are scaled
to O(1) (``state_scale``) for the LU and the error norm.

The integrator's state is ``z = [x / scale, t, Q]``: the scaled model state, time (dt/dt = 1, so
the Jacobian holds df/dt and the non-autonomous problem keeps each method's order) and the
running integrals Q of every rate the model books (shaft and actuator power, each loss category,
the fuel rates, the squared tracking error). The integrals are quadrature states of the same ODE
(dQ/dt = rate(x, t), the rates' exact Jacobian in their rows, their columns zero), so the method
integrates them to its own order from its stages, and their embedded error estimate takes part in
the step's acceptance (``_energy_error``): each energy's error is held to ``rtol`` of the step's
energy throughput, so a steep event inside a step (a relief valve cracking, a check valve
snapping) sends the step back instead of being mis-integrated. Stored energy is a function of the
state and every architecture's instantaneous powers close exactly, so the balance residual
measures the integration error of the run alone.

Step size: a step is accepted when the RMS norm of the state error estimate, weighted by
atol + rtol |z| on the scaled state, and the energy norm are both at most 1 (rtol x the
architecture's ``tolerance_factor`` and ``rtol_factor``); an elementary controller picks the next
step. Steps are at most ``max_step`` (50 ms) long. With time series they land on every output
sample (the series are the states at the samples); a sweep (no time series) lands on none, so a
sweep's row and the recorded run of the same design take different steps and agree at the error
control's level (tests/integration/test_batch_equals_single.py: every energy category within
0.2 % of the shaft energy on generated cycles and designs). The cycle rows: where the
architecture's command rate is continuous (``command_rate`` over ``control.rate_window``:
dc_pump, electric) steps cross them under error control; where it is the table's staircase slope
(valve_hydrostatic's operator, or a window of 0) they land on every row.

A design near a branch point of the equations (dc_pump short_loading near 8.03 s, where the
pilot-operated check valve A nearly closes) can take either branch at an error of the
tolerance's order: a step of that size in a sweep's energy curve is a sign of it.

Under vmap each variant keeps its own step in a while loop per output interval (with time series)
or in one while loop over the whole cycle (without: a sweep's variants need not wait for each
other at every sample); a variant whose state becomes non-finite, or that needs more than
``max_steps_per_sample`` attempts in one interval, stops and is marked (``finite`` false, and
``solver.stalled``), and the others go on. Memory: the loop carries only the state and the running
extrema; time series are decimated to ``output_interval`` (or not recorded at all for sweeps), so
a batch's memory grows with the variant count, not variants x steps.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import math
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np

from . import linalg, programs, sparsity
from .engine import engine_model
from .mechanics import Inputs, Mechanics
from .params import tracing

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
# RODAS4 (Hairer and Wanner, Solving ODEs II, 2nd ed. 1996, sec. IV.7) in the transformed form of
# KPP's Rosenbrock integrators: the strictly lower triangles of A and C, row by row
# (A[i][j] = _RODAS4_A[i (i - 1) / 2 + j], stages 0-based), gamma = 1/4. Stiffly accurate: the
# last stage point is the embedded third-order solution, M = A's last row + (.., 1, 1), E = (0, .., 1)
_RODAS4_A = (1.544, 0.9466785280815826, 0.2557011698983284, 3.314825187068521, 2.896124015972201,
             0.9986419139977817, 1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895,
             1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895, 1.0)
_RODAS4_C = (-5.6688, -2.430093356833875, -0.2063599157091915, -0.1073529058151375, -9.594562251023355,
             -20.47028614809616, 7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160,
             8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136, -6.058818238834054)
RODAS4_A = np.array([[_RODAS4_A[i * (i - 1) // 2 + j] if j < i else 0.0 for j in range(6)] for i in range(6)])
RODAS4_C = np.array([[_RODAS4_C[i * (i - 1) // 2 + j] if j < i else 0.0 for j in range(6)] for i in range(6)])
RODAS4_GAMMA = 0.25
_T_EPS = 1e-9  # [s] adaptive: a cycle row or sample this close ahead counts as reached
# XLA CPU compile options for every simulation program. The MLIR fusion emitters (XLA's CPU default
# in this jaxlib) take about twice as long to compile these programs as the classic elemental
# emitters, for the same run time and results equal to 1e-15 (dc_pump static_loading, one variant:
# compile 8.6-16.1 s -> 4.7-8.1 s in three alternating pairs; N = 256 vectorised: 17-19 s -> 14.5 s,
# run time within the noise). Compiling is most of a comparison's time. EFFCOMPARE_XLA_DEFAULTS=1
# keeps XLA's defaults.
COMPILER_OPTIONS = {} if os.environ.get("EFFCOMPARE_XLA_DEFAULTS", "").strip() in ("1", "true") else {
    "xla_cpu_use_fusion_emitters": False,
}
LANES_MIN_BATCH = 128  # linear_solver="auto": the batch-vectorised elimination from this many variants (below,
# its ~8 s longer compile costs more than it saves: ~10 ms per variant on static_loading)


@dataclasses.dataclass(frozen=True)
class SolverOptions:
    """Solver settings (static under jit).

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

    def lands_on_rows(self, params):
        """Whether adaptive steps land on the cycle rows for these parameters (``land_on_rows``).

        Automatic (None): where the command rate is the table's staircase slope, i.e. without a
        ``control.rate_window`` or with a window of 0. A bool, except for a traced window (inside
        a jitted run), where it is that variant's traced boolean."""
        if self.land_on_rows is not None:
            return bool(self.land_on_rows)
        if "control.rate_window" not in params:
            return True
        window = params["control.rate_window"]
        if isinstance(window, jax.core.Tracer):
            return jnp.logical_not(window > 0.0)
        return bool(np.all(np.asarray(window) <= 0.0))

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


def solver_options(args, record: bool = True) -> SolverOptions:
    """SolverOptions from the command line's --solver, --dt, --rtol, --output-interval (with the
    defaults where absent)."""
    from .errors import InputError

    d = SolverOptions()
    method = getattr(args, "solver", None) or d.method
    dt = getattr(args, "dt", None)
    rtol = getattr(args, "rtol", None)
    for key, v in (("--dt", dt), ("--rtol", rtol)):
        if v is not None and not (math.isfinite(v) and v > 0):
            raise InputError(f"{key} {v!r} is not allowed: it must be a positive number", key=key)
    if rtol is not None and rtol >= 0.1:
        raise InputError(f"--rtol {rtol!r} is not allowed: it must be below 0.1 (1e-3 is the default)", key="--rtol")
    interval = getattr(args, "output_interval", None)
    if interval is not None and not (math.isfinite(interval) and 1e-4 <= interval <= 60.0):
        raise InputError(f"--output-interval {interval!r} is not allowed: it must be a time in seconds from 1e-4 to 60 "
                         "(0.01 is the default)", key="--output-interval")
    return SolverOptions(
        dt=d.dt if dt is None else float(dt),
        output_interval=d.output_interval if interval is None else float(interval),
        record=record,
        method=method,
        rtol=d.rtol if rtol is None else float(rtol),
        atol=d.atol if rtol is None else float(rtol),
    )


@jax.tree_util.register_pytree_node_class
@dataclasses.dataclass(frozen=True)
class CycleArrays:
    """A cycle as arrays for jit (shared by every variant, or batched over cycles).

    ``duration`` is the simulated length; rows after it (padding, so that cycles of different
    row counts stack) are never reached. ``mechanics`` selects the model of a ``Union``
    mechanics (mechanics/union.py) for this cycle; 0 and unused otherwise.

    ``bins`` and ``bin_rate`` are the row lookup of ``row_index`` (``row_lookup``): an index of
    the rows over equal time bins, built by ``from_cycle``; None (a table built by hand, or one
    whose rows bunch too closely) falls back to a binary search.
    """

    time: Any
    cmd: Any
    speed: Any
    engine_speed: Any
    base_torque: Any
    friction: Any
    duration: Any
    mechanics: Any = 0
    bins: Any = None
    bin_rate: Any = None

    @classmethod
    def from_cycle(cls, cycle, rows: int | None = None, mechanics: int = 0, bins: int | None = 0) -> CycleArrays:
        """``rows``: pad to that many rows; ``bins``: the row lookup's bins, at least that many
        (cycles run by one compiled program share its shape: ``stack``); None: no row lookup
        (the binary search)."""
        t = np.asarray(cycle.time - cycle.time[0], dtype=float)
        cols = [cycle.articulation_cmd, cycle.speed, cycle.engine_speed, cycle.base_torque, cycle.tire_friction]
        cols = [np.asarray(c, dtype=float) for c in cols]
        pad = 0 if rows is None else rows - t.size
        if pad > 0:  # hold the last row, at times after the end, spaced as the rows are on average
            # (rows 1 s apart would make a short cycle padded to a long one's rows span thousands
            # of seconds, and the row lookup's bins with it)
            step = t[-1] / (t.size - 1) if t.size > 1 and t[-1] > 0.0 else 1.0
            t = np.concatenate([t, t[-1] + step * (1.0 + np.arange(pad))])
            cols = [np.concatenate([c, np.repeat(c[-1:], pad)]) for c in cols]
        index, rate = (None, None) if bins is None else row_lookup(t, bins)
        f = jnp.asarray
        return cls(  # type: ignore[call-arg]  # mypy does not count the starred columns
            f(t),
            *(f(c) for c in cols),
            f(float(cycle.duration)),
            jnp.asarray(int(mechanics), dtype=jnp.int32),
            None if index is None else jnp.asarray(index, dtype=jnp.int32),
            None if index is None else f(rate),
        )

    @classmethod
    def for_program(cls, cycle, mechanics: int = 0) -> CycleArrays:
        """The cycle as ``run`` passes it to a compiled program: padded to ``program_rows`` rows and
        at least as many row-lookup bins, so that cycles of one mechanics model and size class
        share one program (the padded rows lie after the cycle's end and are never reached; the
        row lookup gives the same index: the same results)."""
        rows = program_rows(cycle.time.size)
        return cls.from_cycle(cycle, rows, mechanics, bins=rows)

    @classmethod
    def stack(cls, cycles, mechanics=None, rows: int | None = None) -> CycleArrays:
        """Several cycles as one CycleArrays with a leading cycle axis (padded to the most rows, or
        ``rows`` and at least as many row-lookup bins, the row lookups to the largest shapes), for
        a call vmapped over cycles."""
        min_bins = 0 if rows is None else rows
        rows = max(c.time.size for c in cycles) if rows is None else rows
        mechanics = mechanics or [0] * len(cycles)
        own = [cls.from_cycle(c, rows, k, min_bins) for c, k in zip(cycles, mechanics, strict=False)]
        # one that falls back to the binary search: all do (one program)
        bins = None if any(a.bins is None for a in own) else max(a.bins.shape[0] for a in own)
        arrays = [cls.from_cycle(c, rows, k, bins) for c, k in zip(cycles, mechanics, strict=False)]
        return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *arrays)

    def tree_flatten(self):
        return (
            self.time,
            self.cmd,
            self.speed,
            self.engine_speed,
            self.base_torque,
            self.friction,
            self.duration,
            self.mechanics,
            self.bins,
            self.bin_rate,
        ), None

    @classmethod
    def tree_unflatten(cls, aux, children):
        return cls(*children)


ROW_LOOKUP_CORRECTIONS = 3  # rows a bin of the row lookup holds at most (row_index's steps)
ROW_LOOKUP_MAX_BINS = 1 << 16  # 256 kB of int32; a table that needs more falls back to the binary search


def row_lookup(t, min_bins: int = 0):
    """The row lookup of the sorted row times ``t`` (from 0): (bins, bins per second), or
    (None, None) for the binary search.

    The span [0, t[-1]] is cut into M equal bins, M the smallest power of two that puts at most
    ``ROW_LOOKUP_CORRECTIONS`` rows in any bin (from the smallest t[i + 3] - t[i]), at least
    ``min_bins`` (cycles stacked for one call share the shape). ``bins[j]`` is the count of rows
    at or before bin j's start, taken a hair (1e-7 of a bin) early because the bin index is
    computed in floating point at run time; ``row_index`` starts there and steps over at most
    ``ROW_LOOKUP_CORRECTIONS`` rows, so that it returns exactly ``searchsorted(t, x,
    side="right")``. Checked here by counting the rows in every bin (a hair wider on both ends):
    a table whose rows bunch closer than that within ``ROW_LOOKUP_MAX_BINS`` bins (or repeat
    one time four times) gets (None, None).
    """
    t = np.asarray(t, dtype=float)
    k = ROW_LOOKUP_CORRECTIONS
    span = float(t[-1])
    if t.size < 2 or not span > 0.0 or not np.all(np.diff(t) >= 0.0):
        return None, None
    gap = float(np.min(t[k:] - t[:-k])) if t.size > k else span
    if not gap > 0.0:
        return None, None
    m = math.ceil(span * (1.0 + 1e-6) / gap)
    if m > ROW_LOOKUP_MAX_BINS:
        return None, None
    # rounded up to a power of two: the bin count is a shape of the compiled program, and cycles
    # of one row count then share a program more often (more bins hold fewer rows each: the same index)
    m = max(int(min_bins), min(1 << (m - 1).bit_length(), ROW_LOOKUP_MAX_BINS))
    width = span / m
    j = np.arange(m)
    hair = 1e-7 * width
    starts = np.searchsorted(t, j * width - hair, side="right")
    ends = np.searchsorted(t, (j + 1) * width + hair, side="right")
    ends[-1] = t.size  # the last bin takes every time after it
    if int(np.max(ends - starts)) > k:
        return None, None
    return starts.astype(np.int32), m / span


def row_index(cyc: CycleArrays, x):
    """``searchsorted(cyc.time, x, side="right")`` (0 .. rows): the count of rows at or before x.

    Through the row lookup (``row_lookup``): a bin index, one gather and
    ``ROW_LOOKUP_CORRECTIONS`` steps over the next rows, where ``jnp.searchsorted``'s binary search is a while loop of
    log2(rows) gathers (measured: 13 % of a dc_pump sweep's kernel time went to the two searches
    of each evaluation of f). The same index, so the same results.
    """
    tg = cyc.time
    rows = tg.shape[0]
    if cyc.bins is None:
        return jnp.searchsorted(tg, x, side="right")
    m = cyc.bins.shape[0]
    j = jnp.clip(jnp.floor(x * cyc.bin_rate), 0, m - 1).astype(jnp.int32)
    k = cyc.bins[j]
    for _ in range(ROW_LOOKUP_CORRECTIONS):
        k = k + ((k < rows) & (tg[jnp.minimum(k, rows - 1)] <= x)).astype(k.dtype)
    return k


def _interp_at(i, x, xp, fp):
    """``jnp.interp(x, xp, fp)`` with its row index ``i`` = clip(searchsorted(xp, x, 'right'), 1,
    rows - 1) given: jax's own formula, operation for operation (the same results)."""
    df = fp[i] - fp[i - 1]
    dx = xp[i] - xp[i - 1]
    delta = x - xp[i - 1]
    epsilon = np.spacing(np.finfo(xp.dtype).eps)
    dx0 = jnp.abs(dx) <= epsilon
    f = jnp.where(dx0, fp[i - 1], fp[i - 1] + (delta / jnp.where(dx0, 1, dx)) * df)
    f = jnp.where(x < xp[0], fp[0], f)
    return jnp.where(x > xp[-1], fp[-1], f)


def _interp_index(cyc: CycleArrays, x):
    return jnp.clip(row_index(cyc, x), 1, cyc.time.shape[0] - 1)


def _slope_at(i, tgrid, values):
    """The slope of segment i - 1 (``_interp_at``'s index): the table's slope at that time."""
    return (values[i] - values[i - 1]) / (tgrid[i] - tgrid[i - 1])


def command_rate(cyc: CycleArrays, t, window, i=None):
    """The articulation command's rate as the controller sees it [rad/s].

    ``window`` [s] (the architecture's ``control.rate_window``): the command's change over the
    last ``window`` seconds, (cmd(t) - cmd(t - window)) / window, as a digital controller
    differentiates its set-point (before the cycle's first row the command is that row's). On a
    straight stretch of the table it is the slope; across a row it ramps from one segment's
    slope to the next within ``window`` (continuous, piecewise linear), where the slope of the
    linear interpolation (``window`` None or 0) is a staircase that
    jumps at every row: in static_loading's rounded corners (a 40 deg/s^2 parabola sampled every
    19.84 ms) a jump of 0.8 deg/s every row, which the feedforward passed on to the servovalve 50
    times a second. With 0 the automatic ``SolverOptions.land_on_rows`` lands the steps on the
    rows again. ``i``: t's row index (``_interp_index``), when the caller has it.
    """
    i = _interp_index(cyc, t) if i is None else i
    slope = _slope_at(i, cyc.time, cyc.cmd)
    if window is None:
        return slope
    w = jnp.where(window > 0.0, window, 1.0)
    windowed = (
        _interp_at(i, t, cyc.time, cyc.cmd) - _interp_at(_interp_index(cyc, t - w), t - w, cyc.time, cyc.cmd)
    ) / w
    return jnp.where(window > 0.0, windowed, slope)  # 0: the table's slope


def inputs_at(cyc: CycleArrays, t, p, mechanics: Mechanics) -> Inputs:
    tg = cyc.time
    i = _interp_index(cyc, t)  # one row lookup for every column (jnp.interp searched per column)
    interp = functools.partial(_interp_at, i, t, tg)
    window = p["control.rate_window"] if "control.rate_window" in p else None
    default_mu = mechanics.default_friction(p, interp(cyc.speed), cyc.mechanics)
    # substitute the default before interpolating: a NaN table would poison reverse-mode
    # gradients through the time state even where jnp.where discards it
    mu = interp(jnp.where(jnp.isnan(cyc.friction), default_mu, cyc.friction))
    return Inputs(
        t=t,
        articulation_cmd=interp(cyc.cmd),
        articulation_cmd_rate=command_rate(cyc, t, window, i),
        speed=interp(cyc.speed),
        acceleration=_slope_at(i, tg, cyc.speed),
        engine_speed=interp(cyc.engine_speed),
        base_torque=interp(cyc.base_torque),
        tire_friction=mu,
        mechanics=cyc.mechanics,
    )


ENGINE_STATE_SCALE = 100.0  # [rad/s] scale of the governed engine's speed state (~1000 rpm)


def model_initial_state(arch, mech: Mechanics, p, inp0: Inputs):
    """The model state at the cycle's start, ``[architecture, mechanics, (engine speed)]`` (SI).

    With the governed engine (``engine.governor``, effcompare/engine.py) its speed is the last
    state, starting at the steady speed under the first row's base load; the architecture and
    mechanics start from the inputs at that speed."""
    engine = engine_model(arch.paramset)
    if engine.governed:
        omega0 = engine.initial_speed(inp0.engine_speed, inp0.base_torque, p)
        inp0 = inp0._replace(engine_speed=omega0)
    xm0 = mech.initial(p, inp0)
    xa0 = arch.initial_state(p, inp0, inp0.articulation_cmd)
    parts = [xa0, xm0] + ([jnp.reshape(omega0, (1,))] if engine.governed else [])
    return jnp.concatenate(parts)


def model_state_scale(arch, mech: Mechanics) -> tuple[float, ...]:
    """The scale of each model state (``model_initial_state``'s layout)."""
    extra = (ENGINE_STATE_SCALE,) if engine_model(arch.paramset).governed else ()
    return tuple(arch.state_scale) + tuple(mech.state_scale) + extra


def _system(arch, mech: Mechanics, p, cyc: CycleArrays):
    """f(y, t) -> (dy/dt, aux) for the coupled architecture + mechanics (+ governed engine) (SI
    state, ``model_initial_state``'s layout).

    Governed engine: the cycle's speed is the governor's set point and the architecture sees the
    engine's actual speed (``Inputs.engine_speed``); the rates gain the engine's brake power and
    the base load's power (``engine_brake``, ``engine_base``: the engine balance)."""
    na = len(arch.state_names)
    engine = engine_model(arch.paramset)  # static: map and full-load curve are constants
    governed = engine.governed

    def f(y, t):
        inp = inputs_at(cyc, t, p, mech)
        omega_set = inp.engine_speed
        xa = y[:na]
        if governed:
            omega = y[-1]
            xm = y[na:-1]
            inp = inp._replace(engine_speed=omega)
        else:
            xm = y[na:]
        phi, phid = mech.articulation(xm)
        ev = arch.evaluate(xa, phi, phid, inp, p)
        dxm, msig = mech.derivatives(xm, ev.joint_torque, inp, p)
        engine_rates: dict = {}
        engine_signals: dict = {}
        if governed:
            domega, brake, steer = engine.speed_derivative(omega, omega_set, inp.base_torque, ev.shaft_power, p)
            set_rate = _slope_at(_interp_index(cyc, t), cyc.time, cyc.engine_speed)  # d(omega_s)/dt
            omega_free, torque_free = engine.free_operating_point(omega_set, set_rate, inp.base_torque, p)
            fuel_steer, fuel_machine = engine.governed_fuel_rates(omega, brake, omega_free, torque_free, p)
            droop = (omega_set - omega) / omega_set
            engine_rates = {
                "engine_brake": brake * omega,
                "engine_base": inp.base_torque * omega,
                # the work a stalled engine's faded deceleration holds back (0 above the stall speed)
                "engine_stall": (brake - inp.base_torque - steer) * omega - p.engine.inertia * omega * domega,
            }
            engine_signals = {
                "engine_speed_set_rpm": omega_set * 30.0 / math.pi,
                "engine_torque_Nm": brake,
                "engine_droop_pct": droop * 100.0,
                "engine_droop_excess": droop - p.engine.droop_max,
                "engine_kinetic_energy_J": 0.5 * p.engine.inertia * omega * omega,
            }
            dy = jnp.concatenate([ev.dx, dxm, jnp.reshape(domega, (1,))])
        else:
            fuel_steer, fuel_machine = engine.steering_fuel_rates(inp.engine_speed, inp.base_torque, ev.shaft_power, p)
            dy = jnp.concatenate([ev.dx, dxm])
        # governed: the load's torque above the full-load curve at the actual speed (reported; the
        # engine's inertia carries it while the speed falls); prescribed: the feasibility limit
        overload = engine.overload(inp.engine_speed, inp.base_torque, ev.shaft_power)
        err = inp.articulation_cmd - phi
        rates = {
            "shaft": ev.shaft_power,
            "actuator": ev.actuator_power,
            **{f"loss_{k}": v for k, v in ev.losses.items()},
            "fuel_steering": fuel_steer,
            "fuel_machine": fuel_machine,
            "tracking_sq": err * err,
            **engine_rates,
        }
        signals = {
            **ev.signals,
            **msig,
            "time_s": t,
            "articulation_cmd_deg": jnp.degrees(inp.articulation_cmd),
            "articulation_deg": jnp.degrees(phi),
            "articulation_rate_deg_s": jnp.degrees(phid),
            "speed_kmh": inp.speed * 3.6,
            "engine_speed_rpm": inp.engine_speed * 30.0 / math.pi,
            "shaft_power_W": ev.shaft_power,
            "fuel_rate_g_s": fuel_steer * 1e3,
            "machine_fuel_rate_g_s": fuel_machine * 1e3,
            "engine_overload_Nm": overload,
            "stored_energy_J": ev.stored_energy,
            "tracking_error_deg": jnp.degrees(err),
            **{f"loss_{k}_W": v for k, v in ev.losses.items()},
            **engine_signals,
        }
        return dy, {"rates": rates, "signals": signals}

    return f


def rodas3_step(g, factorize, z, h, jac=None):
    """One RODAS3 step of z' = f(z) (module docstring), ``g(z) -> (f(z), (f(z), aux))``,
    ``factorize(J, gamma h) -> solve``, ``solve(r) -> (u, ok)`` with (I - gamma h J) u = r.

    Returns (z_new, error estimate K4, aux at z, all solves ok, f(z), f(z4)) with z4 the embedded
    second-order solution. Coefficients: KPP's Rodas3 (a21 = 0, a31 = 2, a32 = 0, a41 = 2, a42 = 0,
    a43 = 1; c21 = 4, c31 = 1, c32 = -1, c41 = 1, c42 = -1, c43 = -8/3; m = (2, 0, 1, 1),
    e = (0, 0, 0, 1), gamma = 1/2), checked by tests/test_integrator.py (orders 3 and 2, stiff decay).
    ``jac(z) -> (J, (f(z), aux))``: the Jacobian (default ``jax.jacfwd(g, has_aux=True)``).
    """
    jac, (f0, aux0) = (jac or jax.jacfwd(g, has_aux=True))(z)
    gh = 0.5 * h  # gamma h, gamma = 1/2
    solve = factorize(jac, gh)  # (1/(gamma h) - J) K = r  <=>  K = gamma h (I - gamma h J)^-1 r
    u1, ok1 = solve(f0)
    k1 = gh * u1
    u2, ok2 = solve(f0 + (4.0 / h) * k1)  # stage 2 reuses f(z)
    k2 = gh * u2
    f3, _ = g(z + 2.0 * k1)
    u3, ok3 = solve(f3 + (k1 - k2) / h)
    k3 = gh * u3
    z4 = z + 2.0 * k1 + k3  # the embedded second-order solution
    f4, _ = g(z4)
    u4, ok4 = solve(f4 + (k1 - k2 - (8.0 / 3.0) * k3) / h)
    k4 = gh * u4
    return z4 + k4, k4, aux0, ok1 & ok2 & ok3 & ok4, f0, f4


def rodas4_step(g, factorize, z, h, jac=None):
    """One RODAS4 step of z' = f(z) (module docstring), with ``g``, ``factorize`` and ``jac`` as for
    ``rodas3_step``. Stages 2-6 run in a ``lax.scan`` over the rows of A and C, so the program
    holds one copy of the model for them (unrolled, the six evaluations made valve_hydrostatic's
    compile 1.4x longer: 15.4 s against 10.9 s; the same steps and results).

    Returns (z_new, error estimate K6, aux at z, all solves ok, f(z), f(z6)) with z6, the last
    stage point, the embedded third-order solution. Checked by tests/test_integrator.py (orders 4
    and 3, stiff decay).
    """
    a_rows, c_rows = jnp.asarray(RODAS4_A, z.dtype), jnp.asarray(RODAS4_C, z.dtype)
    s = a_rows.shape[0]
    jac, (f0, aux0) = (jac or jax.jacfwd(g, has_aux=True))(z)
    gh = RODAS4_GAMMA * h
    solve = factorize(jac, gh)  # (1/(gamma h) - J) K = r  <=>  K = gamma h (I - gamma h J)^-1 r
    u1, ok1 = solve(f0)
    ks0 = jnp.zeros((s,) + z.shape, z.dtype).at[0].set(gh * u1)

    def stage(carry, row):
        ks, ok = carry
        a, c, i = row
        fi, _ = g(z + a @ ks)
        u, oki = solve(fi + (c / h) @ ks)
        return (ks.at[i].set(gh * u), ok & oki), fi

    (ks, ok), fs = jax.lax.scan(stage, (ks0, ok1), (a_rows[1:], c_rows[1:], jnp.arange(1, s)))
    z6 = z + a_rows[-1] @ ks
    return z6 + ks[-1], ks[-1], aux0, ok, f0, fs[-1]


def _extrema(sig):
    """Running extrema tracked over every step: name -> (signal key, 'max'|'min', transform)."""
    return {
        "tracking_max": jnp.abs(sig["tracking_error_deg"]),
        "peak_pressure": sig.get("peak_pressure_Pa", jnp.nan),
        "peak_shaft_power": sig["shaft_power_W"],
        "min_low_pressure": -sig.get("low_pressure_Pa", jnp.nan),
        "peak_motor_current": jnp.abs(sig.get("motor_current_A", jnp.nan)),
        "peak_bus_power": sig.get("bus_power_W", jnp.nan),
        "peak_motor_voltage": jnp.abs(sig.get("motor_voltage_V", jnp.nan)),
        # base + steering torque above the engine's full-load torque: largest excess, and the
        # first time it is positive (as -t, so that the running max keeps the earliest)
        "engine_overload": sig["engine_overload_Nm"],
        "engine_overload_first": jnp.where(sig["engine_overload_Nm"] > 0.0, -sig["time_s"], -jnp.inf),
        # the engine's lowest speed (as -rpm); governed: its largest droop below the set point [%]
        # and the first time the droop passes engine.droop_max (as -t)
        "engine_speed_min": -sig["engine_speed_rpm"],
        **(
            {
                "engine_droop": sig["engine_droop_pct"],
                "engine_droop_first": jnp.where(sig["engine_droop_excess"] > 0.0, -sig["time_s"], -jnp.inf),
            }
            if "engine_droop_pct" in sig
            else {}
        ),
    }


# [J/s] power scale of the energy integrals' absolute tolerance: a step's energy error may be
# ``atol`` x this x the step length even where almost no power flows (a steering system at rest)
ENERGY_RATE_SCALE = 1e3
# [kg/s] the same for the fuel integrals: 1 kW at a diesel's typical 250 g/kWh
FUEL_RATE_SCALE = 1e3 * 0.25 / 3.6e6
# the running integrals that are not under error control (a metric's integrand, not an energy)
_UNCONTROLLED = ("tracking_sq",)


def simulate(arch, mech: Mechanics, options: SolverOptions, n_out: int, per: int, p, cyc: CycleArrays):
    """Simulate one variant (pure; jit with arch, mech, options, n_out, per static).

    The integrator's state is ``z = [x / scale, t, Q]``: the scaled model state (architecture,
    mechanics and, with the governed engine, the engine's speed: ``model_initial_state``), time
    (dt/dt = 1) and the running integrals Q of every rate the model books (shaft and actuator
    power, each loss, the fuel rates, the squared tracking error, the governed engine's brake and
    base-load power; dQ/dt = rate(x, t)). The quadratures are part of
    the ODE the Rosenbrock method solves, with the exact Jacobian of the rates in its rows (their
    columns are zero: nothing depends on Q), so an integral is computed to the method's order from
    its stages and carries the embedded error estimate like any state. The step is accepted only
    when the energies' errors are within tolerance too (``_energy_error``): a steep event (a relief
    valve cracking, a check valve snapping) inside a long step sends the step back instead of being
    mis-integrated, and the balance residual is held at the error control's level whatever the
    valve laws' steepness.
    """
    f = _system(arch, mech, p, cyc)
    inp0 = inputs_at(cyc, jnp.asarray(0.0), p, mech)
    y0 = model_initial_state(arch, mech, p, inp0)
    scale = jnp.asarray(model_state_scale(arch, mech))
    m = y0.shape[0]  # model states; z[m] is time, z[m + 1:] the integrals
    ne = 1 if engine_model(arch.paramset).governed else 0  # the governed engine's speed: the last model state
    na, nm = len(arch.state_names), m - len(arch.state_names) - ne
    duration = cyc.duration
    # the rates' names, in the order of the integrals in z (read off a trace: nothing is computed)
    rate_shapes = jax.eval_shape(lambda: f(y0, jnp.asarray(0.0))[1]["rates"])
    rkeys = list(rate_shapes)
    nq = len(rkeys)
    # the states the error norm counts (a Union's selected model; all states otherwise), time excluded
    mw = mech.error_weights(inp0)
    weights = jnp.concatenate([jnp.ones(na), jnp.ones(nm) if mw is None else mw, jnp.ones(ne)])
    eye = jnp.eye(m)

    def rvec(rates):
        return jnp.stack([rates[k] for k in rkeys])

    def evec(signals):
        e = _extrema(signals)
        return jnp.stack([e[k] for k in ekeys])

    def augmented(sys_f):
        def rhs(z):
            dy, aux = sys_f(z[:m] * scale, z[m])
            return jnp.concatenate([dy / scale, jnp.ones(1), rvec(aux["rates"])]), aux

        return rhs

    rhs_aug = augmented(f)

    def g(z):
        out, aux = rhs_aug(z)
        return out, (out, aux)

    # traced once and reused as a jaxpr: the step calls g (and its Jacobian) in several places, and
    # each call would re-run the model's Python (tracing time). XLA inlines the call: the same
    # program, bitwise the same results
    g = jax.jit(g)
    z0 = jnp.concatenate([y0 / scale, jnp.zeros(1 + nq)])
    if options.sparse_jacobian:  # one tangent per colour of the structural pattern (sparsity.py)

        def rhs(z, p, cyc):
            return augmented(_system(arch, mech, p, cyc))(z)[0]

        jacobian = sparsity.jacfwd(g, sparsity.jacobian_pattern(rhs, z0, p, cyc))
    else:
        jacobian = jax.jacfwd(g, has_aux=True)

    def factorize(jac, gh):
        """solve(r) -> (u, ok) with (I - gh J) u = r for z = [x, t, Q]. Time and the integrals
        feed nothing (their columns of J are zero) and dt/dt = 1 (the time row is zero), so only
        the state rows are factored:

            u_t = r_t,   (I - gh J_xx) u_x = r_x + gh J_xt u_t,   u_Q = r_Q + gh (J_Qx u_x + J_Qt u_t)."""
        w = eye - gh * jac[:m, :m]
        jt = gh * jac[:m, m]
        jq = gh * jac[m + 1 :, : m + 1]
        if options.method == "fixed" or options.linear_solver != "lanes":  # LAPACK's pivoted LU
            # (the fixed step is differentiated by size --refine: custom_vmap has no reverse mode)
            lu_pivoted = jsl.lu_factor(w)

            def solve_x(r):
                return jsl.lu_solve(lu_pivoted, r), jnp.asarray(True)
        else:
            lu_lanes = linalg.factor(w)  # batch-vectorised elimination, backward-error-checked (effcompare/linalg.py)

            def solve_x(r):
                return linalg.solve(lu_lanes, r)

        def solve(r):
            ux, ok = solve_x(r[:m] + jt * r[m])
            uxt = jnp.concatenate([ux, r[m : m + 1]])
            uq = r[m + 1 :] + jnp.dot(jq, uxt, precision=jax.lax.Precision.HIGHEST)
            return jnp.concatenate([uxt, uq]), ok

        return solve

    def ros2(z, h):
        """One ROS2 step from z: (z_new, error estimate, aux at z, linear solves passed their check)."""
        jac, (f0, aux0) = jacobian(z)
        solve = factorize(jac, GAMMA * h)
        k1, ok1 = solve(f0)
        f1, _ = g(z + h * k1)
        k2, ok2 = solve(f1 - 2.0 * k1)
        return z + (1.5 * h) * k1 + (0.5 * h) * k2, (0.5 * h) * (k1 + k2), aux0, ok1 & ok2

    def stiffly_accurate(step):
        def one(z, h):
            z_new, err, aux0, ok, _, _ = step(g, factorize, z, h, jacobian)
            return z_new, err, aux0, ok

        return one

    adaptive_steps = {"rodas3": stiffly_accurate(rodas3_step), "rodas4": stiffly_accurate(rodas4_step), "ros2": ros2}
    rstep = adaptive_steps[options.scheme] if options.method == "adaptive" else ros2

    _, (_, aux_start) = g(z0)
    ext0 = {k: jnp.full_like(v, -jnp.inf) for k, v in _extrema(aux_start["signals"]).items()}
    ekeys = list(ext0)

    if options.method == "fixed":
        h = duration / (n_out * per)

        def step(carry, _):
            z, ext = carry
            z_new, _, aux0, _ = rstep(z, h)
            return (z_new, jnp.fmax(ext, evec(aux0["signals"]))), None

        def sample(carry, _):
            _, (_, aux) = g(carry[0])
            carry, _ = jax.lax.scan(step, carry, None, length=per)
            return carry, (aux["signals"] if options.record else None)

        (z_end, ext), series = jax.lax.scan(sample, (z0, jnp.stack([ext0[k] for k in ekeys])), None, length=n_out)
        stats = {
            "steps": jnp.asarray(n_out * per),
            "rejected": jnp.asarray(0),
            "min_step": h,
            "max_step": h,
            "stalled_at": jnp.asarray(jnp.nan),
            "stalled": jnp.asarray(False),
            "lu_rejections": jnp.asarray(0),
        }
        alive = jnp.asarray(True)
    else:
        factor = float(getattr(arch, "tolerance_factor", 1.0))
        rtol, atol = options.rtol * factor * float(getattr(arch, "rtol_factor", 1.0)), options.atol * factor
        # this cycle's own samples (a batch of cycles shares the longest one's count n_out; a
        # shorter cycle keeps its own output_interval and holds its end state for the rest)
        n_own = jnp.maximum(1, jnp.ceil(duration / options.output_interval - 1e-9)).astype(jnp.int32)
        interval = duration / n_own
        tgrid = cyc.time
        land = options.record or options.land_on_samples  # time series: steps land on every sample
        land_rows = options.lands_on_rows(p)
        energy_error = _energy_error(rkeys, rtol, atol)

        def attempt(c, t_target):
            z, ext, h, alive, st, iters = c
            t = z[m]
            t_stop = t_target if land else duration
            if land_rows is not False:  # the next cycle row after t: the inputs' slopes jump there
                row = jnp.clip(row_index(cyc, t + _T_EPS), 0, tgrid.shape[0] - 1)
                t_row = jnp.minimum(t_stop, jnp.where(tgrid[row] > t, tgrid[row], t_stop))
                t_stop = t_row if land_rows is True else jnp.where(land_rows, t_row, t_stop)
            hh = jnp.minimum(jnp.minimum(h, t_stop - t), options.max_step)
            clipped = hh < h
            z_new, err, aux0, solved = rstep(z, hh)
            ext = jnp.fmax(ext, evec(aux0["signals"]))  # at z: an accepted point
            sc = atol + rtol * jnp.maximum(jnp.abs(z[:m]), jnp.abs(z_new[:m]))
            en_x = jnp.sqrt(jnp.sum(weights * jnp.square(err[:m] / sc)) / jnp.sum(weights))
            en = jnp.maximum(en_x, energy_error(err[m + 1 :], z_new[m + 1 :] - z[m + 1 :], hh))
            finite = jnp.all(jnp.isfinite(z_new)) & jnp.isfinite(en)
            en = jnp.where(finite, en, jnp.inf)
            # a factorisation that failed its backward-error check rejects the step (quartered below:
            # W -> I as h -> 0, where the elimination without row exchanges is stable)
            lu_reject = finite & ~solved & (hh > options.dt_min)
            accept = ((en <= 1.0) | ((hh <= options.dt_min) & finite)) & ~lu_reject
            # elementary controller, at most 2x up: exponent 1/(q+1) for the embedded order q (RODAS4
            # 1/4, RODAS3 1/3, ROS2 1/2). After a rejection the step shrinks faster (one order lower:
            # RODAS4 err^-1/3, RODAS3 err^-1/2, ROS2 1/err):
            # at a slope jump (valve switching, servo input step) the error falls one order slower
            # than in smooth flow, and the smooth-flow cut would be rejected again
            en_ = jnp.where(en > 0, en, 1e-10)
            grow, cut = {"rodas4": (0.25, 1.0 / 3.0), "rodas3": (1.0 / 3.0, 0.5)}.get(options.scheme, (0.5, 1.0))
            fac = jnp.where(en_ <= 1.0, jnp.clip(0.9 * en_**-grow, 0.2, 2.0), jnp.clip(0.9 * en_**-cut, 0.1, 0.9))
            h_next = hh * jnp.where(lu_reject, 0.25, fac)
            h_next = jnp.where(accept & clipped, jnp.maximum(h_next, h), h_next)
            # the step sequence is held fixed under differentiation (forward-mode derivatives of a
            # run are those of the same steps at the perturbed parameters, as a fixed step's are):
            # through the controller's err^-1/4 the tangent of a near-zero error estimate is unbounded
            h_next = jax.lax.stop_gradient(jnp.maximum(h_next, options.dt_min))
            t_new = jnp.where(hh >= t_stop - t, t_stop, t + hh)
            z = jnp.where(accept, z_new.at[m].set(t_new), z)
            st = {
                "steps": st["steps"] + accept.astype(st["steps"].dtype),
                "rejected": st["rejected"] + (~accept).astype(st["rejected"].dtype),
                "min_step": jnp.where(accept, jnp.minimum(st["min_step"], hh), st["min_step"]),
                "max_step": jnp.where(accept, jnp.maximum(st["max_step"], hh), st["max_step"]),
                "stalled_at": st["stalled_at"],
                "lu_rejections": st["lu_rejections"] + lu_reject.astype(st["steps"].dtype),
            }
            iters = iters + 1
            within = iters < options.max_steps_per_sample
            st["stalled_at"] = jnp.where(alive & ~within & jnp.all(jnp.isfinite(z)), z[m], st["stalled_at"])
            alive = alive & jnp.all(jnp.isfinite(z)) & within
            return (z, ext, h_next, alive, st, iters)

        def sample(carry, k):
            _, (_, aux) = g(carry[0])
            t_target = jnp.where(k >= n_own - 1, duration, (k + 1) * interval)
            c = carry + (jnp.asarray(0),)
            c = jax.lax.while_loop(lambda c: c[3] & (c[0][m] < t_target - _T_EPS), lambda c: attempt(c, t_target), c)
            return c[:-1], (aux["signals"] if options.record else None)

        def whole(c):
            """No time series: one while loop over the whole cycle, the same attempts as ``sample``'s.

            Each variant keeps its own sample index k (and, with ``land_on_samples``, lands on the
            same samples, so that a sweep takes exactly the steps of a recorded run), but the
            variants of a batch do not wait for each other at every sample: the loop runs as many
            attempts as the busiest variant needs over the cycle, not the sum over the samples of
            the busiest in each."""

            def body(c):
                k = c[-1]
                t_target = jnp.where(k >= n_own - 1, duration, (k + 1) * interval)
                c = attempt(c[:-1], t_target)
                t = c[0][m]
                reached = t >= t_target - _T_EPS
                # without landing a step may pass several samples: k follows the time
                k_new = k + 1 if land else jnp.minimum(jnp.floor((t + _T_EPS) / interval).astype(k.dtype), n_own - 1)
                return c[:-1] + (jnp.where(reached, 0, c[-1]), jnp.where(reached, k_new, k))

            c = jax.lax.while_loop(
                lambda c: c[3] & (c[0][m] < duration - _T_EPS), body, c + (jnp.asarray(0), jnp.asarray(0))
            )
            return c[:-2]

        st0 = {
            "steps": jnp.asarray(0),
            "rejected": jnp.asarray(0),
            "min_step": jnp.asarray(jnp.inf),
            "max_step": jnp.asarray(0.0),
            "stalled_at": jnp.asarray(jnp.nan),
            "lu_rejections": jnp.asarray(0),
        }
        h0 = jnp.asarray(float(options.dt))
        carry0 = (z0, jnp.stack([ext0[k] for k in ekeys]), h0, jnp.asarray(True), st0)
        if options.record:
            (z_end, ext, _, alive, stats), series = jax.lax.scan(sample, carry0, jnp.arange(n_out))
        else:
            z_end, ext, _, alive, stats = whole(carry0)
        h = duration / jnp.maximum(stats["steps"], 1)
        stats["stalled"] = jnp.isfinite(stats["stalled_at"])

    integrals = {k: z_end[m + 1 + i] for i, k in enumerate(rkeys)}
    _, (_, aux_end) = g(z_end)
    e_end = evec(aux_end["signals"])
    extrema = {k: jnp.fmax(ext[i], e_end[i]) for i, k in enumerate(ekeys)}
    out = {
        "integrals": integrals,
        "extrema": extrema,
        "stored_start": aux_start["signals"]["stored_energy_J"],
        "stored_end": aux_end["signals"]["stored_energy_J"],
        "final_state": z_end[: m - ne] * scale[: m - ne],  # architecture and mechanics
        "finite": alive & jnp.all(jnp.isfinite(z_end)),
        "duration": duration,
        "step": h,  # fixed: the step; adaptive: the mean accepted step
        "solver": stats,
    }
    if ne:
        out["engine_kinetic_start"] = aux_start["signals"]["engine_kinetic_energy_J"]
        out["engine_kinetic_end"] = aux_end["signals"]["engine_kinetic_energy_J"]
        out["engine_speed_end"] = z_end[m - 1] * scale[m - 1]
    if options.record:
        last = jax.tree_util.tree_map(lambda a: a[None], aux_end["signals"])
        out["series"] = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), series, last)
    return out


def _energy_error(rkeys, rtol, atol):
    """``norm(err, delta, h)``: the error of a step's integrals against their tolerance (<= 1 passes).

    ``err``: the embedded error estimate of each integral, ``delta``: its increment over the step,
    ``h``: the step. The energies (shaft, actuator and every loss) share one scale, the step's
    energy throughput: ``rtol`` x the sum of their |increments| + ``atol`` x ``ENERGY_RATE_SCALE`` x h,
    so that the errors of the steps add up to at most about ``rtol`` of the energy that flows over
    the cycle, whichever category a steep event falls in. Each fuel integral is held to ``rtol`` of
    its own increment (+ ``atol`` x ``FUEL_RATE_SCALE`` x h). The governed engine's brake and
    base-load energies (``engine_*``) share a scale of their own, their throughput over the step
    (tens of kW: in the steering's scale they would loosen its control). The largest ratio counts."""
    energy = np.array([k in ("shaft", "actuator") or k.startswith("loss_") for k in rkeys])
    fuel = np.array([k.startswith("fuel_") for k in rkeys])
    engine = np.array([k.startswith("engine_") for k in rkeys])
    unknown = [
        k
        for k in rkeys
        if not (
            k in ("shaft", "actuator")
            or k.startswith(("loss_", "fuel_", "engine_"))
            or k in _UNCONTROLLED
        )
    ]
    if unknown:
        raise ValueError(f"integrals with no error scale: {unknown}")

    def norm(err, delta, h):
        throughput = jnp.sum(jnp.where(energy, jnp.abs(delta), 0.0))
        sc = jnp.where(
            energy, rtol * throughput + atol * ENERGY_RATE_SCALE * h, rtol * jnp.abs(delta) + atol * FUEL_RATE_SCALE * h
        )
        ratio = jnp.where(energy | fuel, jnp.abs(err) / sc, 0.0)
        if engine.any():  # the governed engine's brake and base-load energies: their own throughput
            engine_sc = rtol * jnp.sum(jnp.where(engine, jnp.abs(delta), 0.0)) + atol * ENERGY_RATE_SCALE * h
            ratio = jnp.where(engine, jnp.abs(err) / engine_sc, ratio)
        return jnp.max(ratio)

    return norm


def _traced(arch, mech, options, n_out, per, p, cyc):
    """``simulate`` as ``_compiled`` traces it: a numeric parameter that the architecture reads
    from its parameter set rather than from ``p`` raises (params.tracing), unless its build read
    it (then it is part of the architecture's key)."""
    with tracing():
        return simulate(arch, mech, options, n_out, per, p, cyc)


# The static shapes ``run`` and ``run_cycles`` give a program, rounded up to powers of two with these
# floors, so that cycles of one mechanics model share compiled programs (in a process and in the
# persistent compilation cache): cycles up to 512 rows and 20.48 s (static_loading, lane_change_20kmh,
# short hand-made ones) run on one program per architecture, mechanics and solver setting. The cost
# of the padding: a sample past the cycle's end is one evaluation of the model and no step (a 2 s
# cycle has 1,848 of them), a padded row none.
PROGRAM_ROWS_MIN = 512
PROGRAM_SAMPLES_MIN = 2048


def _bucket(n: int, floor: int) -> int:
    return max(floor, 1 << (max(int(n), 1) - 1).bit_length())


def program_rows(rows: int) -> int:
    """Cycle rows of the program for a cycle of ``rows`` rows (``CycleArrays.for_program``)."""
    return _bucket(rows, PROGRAM_ROWS_MIN)


def program_grid(options: SolverOptions, duration: float) -> tuple[int, int]:
    """(n_out, per): the static sample and step counts of the program for a cycle of ``duration``.

    Adaptive: the program takes the cycle's own samples from its traced duration (as for a batch
    of cycles), so the sample count is only an upper bound: without time series (1, 1); with
    them the cycle's count rounded up (``PROGRAM_SAMPLES_MIN``), the series cut back to the
    cycle's own samples afterwards (``trim_series``). Fixed step: the count sets the step, (n_out,
    per) as ``options.grid`` gives them."""
    n_out, per, _ = options.grid(duration)
    if options.method != "adaptive":
        return n_out, per
    if not options.record:
        return 1, 1
    return _bucket(n_out, PROGRAM_SAMPLES_MIN), 1


def trim_series(series: dict, options: SolverOptions, duration: float, axis: int = 0) -> dict:
    """An adaptive run's time series (``axis``: the samples) cut to the cycle's own samples and its
    end state, from a program that holds more (``program_grid``)."""
    n_own = options.grid(duration)[0]
    if options.method != "adaptive" or next(iter(series.values())).shape[axis] == n_own + 1:
        return series
    take = np.r_[0:n_own, -1]
    return {k: np.take(v, take, axis=axis) for k, v in series.items()}


@functools.lru_cache(maxsize=16)  # each compiled program maps ~1,000 memory regions (vm.max_map_count)
def _compiled(arch, mech, options, n_out, per, batched, over_cycles=False, devices=1):
    """The jitted simulation, one per distinct set of static arguments: architectures and
    mechanics compare by structure (architectures/base.py), so every case, chunk and override
    of one design shares it (and ``executable``'s compiled programs).

    ``batched``: vmapped over the variants (params' leading axis); with ``devices`` > 1 the
    variants are split over that many devices (``jax.shard_map``): each device runs the vmapped
    program on its share, its own adaptive loop, at the same time as the others (no
    communication: a device's loop ends when its own variants are done). The batch must be a
    multiple of ``devices`` (``call_batched`` pads it)."""
    fn = functools.partial(_traced, arch, mech, options, n_out, per)
    if batched:
        fn = jax.vmap(fn, in_axes=(0, None))
        if devices > 1:
            from jax.sharding import Mesh, PartitionSpec

            mesh = Mesh(np.array(jax.devices()[:devices]), ("variants",))
            # check_vma=False: the loop's carries start as constants and become per-variant
            # values, which the replication checker would have to be told about one by one
            fn = jax.shard_map(
                fn,
                mesh=mesh,
                in_specs=(PartitionSpec("variants"), PartitionSpec()),
                out_specs=PartitionSpec("variants"),
                check_vma=False,
            )
    if over_cycles:
        fn = jax.vmap(fn, in_axes=(None, 0))
    what = (arch, mech, options, n_out, per, batched, over_cycles, devices)
    return Program(fn, ", ".join(programs.describe(w) for w in what), devices if batched else 1)


class Program:
    """A simulation program: the function ``fn`` of (params, cycle arrays), its ``jitted`` form,
    the text of the static arguments that determine it (``description``: with the arguments'
    shapes it names the program in the store, effcompare/programs.py) and the devices a batch is
    split over. ``executable`` compiles it (from the store where it is enabled)."""

    def __init__(self, fn, description: str, devices: int = 1):
        self.fn = fn
        self.jitted = jit(fn)
        self.description = description
        self.devices = devices

    def __call__(self, *args):
        return executable(self, *args)(*args)

    def lower(self, *args):
        """``jax.jit(fn).lower``: the program traced in this process."""
        return self.jitted.lower(*args)

    def compile(self, *args):
        """A callable of ``args``'s structure running the compiled program: the stored export
        where the store has it, else exported now (and stored), else (the store off, or the
        export failed: logged) ``jitted`` compiled directly."""
        leaves, tree = jax.tree_util.tree_flatten(args)
        leaves = [np.asarray(x) for x in leaves]
        if programs.store() is None:
            programs.log(None, "traced", "the program store is off")
            return self.lower(*args).compile()
        shapes = tuple((x.shape, str(x.dtype)) for x in leaves)
        name = programs.program_name(self.description, str(tree), shapes, COMPILER_OPTIONS)
        if name is None:
            programs.log(None, "traced", "the program's description holds an object address")
            return self.lower(*args).compile()
        exported, how, reason = programs.load(name), "loaded", ""
        if exported is None:
            how = "exported"
            try:
                flat = jax.jit(lambda *xs: self.fn(*jax.tree_util.tree_unflatten(tree, xs)))
                exported = jax.export.export(flat)(*(jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves))
            except Exception as exc:  # e.g. a custom call without a stability guarantee
                programs.log(name, "traced", f"export failed: {type(exc).__name__}: {str(exc)[:300]}")
                return self.lower(*args).compile()
            reason = programs.save(name, exported)
        kw = {}
        if self.devices > 1:  # the exported call runs in a context of the devices it was exported for
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            mesh = Mesh(np.array(jax.devices()[: self.devices]), ("variants",))
            n_params = len(jax.tree_util.tree_leaves(args[0]))
            split, whole = NamedSharding(mesh, PartitionSpec("variants")), NamedSharding(mesh, PartitionSpec())
            kw = {"in_shardings": tuple([split] * n_params + [whole] * (len(leaves) - n_params)),
                  "out_shardings": split}
        compiled = jit(exported.call, **kw).lower(*leaves).compile()
        programs.log(name, how, reason)

        def call(*a):
            return compiled(*(np.asarray(x) for x in jax.tree_util.tree_leaves(a)))

        return call


def batch_devices(n: int) -> int:
    """Devices a batch of ``n`` variants is split over: every device of JAX's default backend (on
    the CPU one per core, ``effcompare.set_cpu_devices``; ``EFFCOMPARE_DEVICES`` sets the count),
    at most ``n``; 1 when host threads (``EFFCOMPARE_THREADS`` > 1) split the batch instead."""
    if host_threads() > 1:
        return 1
    return max(1, min(len(jax.devices()), n))


def jit(fn, **kw):
    """``jax.jit`` with effcompare's compile options (``COMPILER_OPTIONS``)."""
    return jax.jit(fn, compiler_options=dict(COMPILER_OPTIONS) or None, **kw)


_EXECUTABLES: collections.OrderedDict = collections.OrderedDict()
_EXECUTABLES_LOCK = threading.Lock()
_EXECUTABLES_KEEP = 8


def host_threads() -> int:
    """Host threads that run parts of a batch side by side: ``EFFCOMPARE_THREADS``, default 1.

    EXPERIMENTAL above 1. XLA's CPU runtime runs a compiled call on the calling thread and
    releases the GIL, so two parts on two threads ran 1.8x faster on 2 cores (N = 256,
    benchmarks/README.md); but the same runs deadlocked now and then (a 256-variant sweep stopped
    at 0 % CPU in 2 of about 8 tries, and every try under XLA's single-thread flags), so one
    thread is the default and the flags force it. By default a batch is split over the CPU
    devices instead (``batch_devices``), which host threads above 1 turn off.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "intra_op_parallelism_threads=1" in flags or "xla_cpu_multi_thread_eigen=false" in flags:
        return 1
    env = os.environ.get("EFFCOMPARE_THREADS", "").strip()
    if not env:
        return 1
    try:
        return max(1, int(env))
    except ValueError:
        raise ValueError(f"EFFCOMPARE_THREADS={env!r} is not a whole number of threads") from None


def executable(jitted, *args):
    """The compiled executable of ``jitted`` for these argument shapes (compiled once, then reused).

    Ahead-of-time, so that the compile is done once before threads call it (and can be timed
    apart: ``benchmarks/``).
    """
    leaves, tree = jax.tree_util.tree_flatten(args)
    key = (jitted, tree, tuple((np.shape(x), str(getattr(x, "dtype", None) or np.result_type(x))) for x in leaves))
    with _EXECUTABLES_LOCK:
        ex = _EXECUTABLES.get(key)
        if ex is None:
            ex = _EXECUTABLES[key] = (jitted.compile(*args) if isinstance(jitted, Program)
                                      else jitted.lower(*args).compile())
            while len(_EXECUTABLES) > _EXECUTABLES_KEEP:  # the oldest go: their code is unmapped
                _EXECUTABLES.popitem(last=False)
        _EXECUTABLES.move_to_end(key)
    return ex


def split_batch(params, threads: int):
    """(parts, n): the leading (variant) axis cut into ``threads`` equal parts, the last padded
    by repeating the last variant so that every part has the same shape (one compile)."""
    n = int(np.shape(jax.tree_util.tree_leaves(params)[0])[0])
    t = max(1, min(threads, n))
    m = -(-n // t)
    padded = pad_batch(params, t)  # t * m variants
    return [jax.tree_util.tree_map(lambda a, i=i: np.asarray(a)[i * m : (i + 1) * m], padded) for i in range(t)], n


# A batch runs in sequential calls of at most this many variants per device (``chunk_batch``).
# Measured on dc_pump static_loading on 2 devices of a 2-vCPU VM: 1.8-2.1 ms per variant with 128
# and 242 variants per device, 3.1-3.5 ms with 512 (the largest arrays of a kernel, the Jacobian's
# tangents and the LU, reach ~0.5 MB there: more than the core's cache holds); on another VM one
# call of 512 per device cost the same as 128, so the best size depends on the machine's cache.
MAX_LANES_PER_DEVICE = 256


def lanes_per_device(n: int, devices: int = 1) -> int:
    """The variants per device of each call ``chunk_batch`` makes of n variants (what
    ``SolverOptions.for_batch`` chooses the linear solver by): n over the fewest calls of at most
    ``MAX_LANES_PER_DEVICE`` per device, rounded up."""
    calls = max(1, -(-n // (MAX_LANES_PER_DEVICE * devices)))
    per_call = -(-n // calls)  # ceiling divisions
    return -(-per_call // devices)


def chunk_batch(params, devices: int = 1):
    """(chunks, n): the variants of ``params`` in k equal chunks of at most
    ``MAX_LANES_PER_DEVICE`` x ``devices`` variants, each a multiple of ``devices`` (the last padded
    by repeating the last variant: one shape, one compile). One chunk when the batch fits."""
    n = int(np.shape(jax.tree_util.tree_leaves(params)[0])[0])
    m = lanes_per_device(n, devices) * devices  # variants per call
    k = -(-n // m)
    idx = np.minimum(np.arange(k * m), n - 1)
    padded = jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], params) if k * m != n else params
    return [jax.tree_util.tree_map(lambda a, i=i: np.asarray(a)[i * m : (i + 1) * m], padded) for i in range(k)], n


def call_batched(jitted, params, cyc, threads: int | None = None, compiled=None, devices: int = 1):
    """Run a vmapped, jitted simulation over the variants of ``params`` on ``threads`` host threads.

    With one thread (the default, see ``host_threads``) the batch runs in sequential calls of one
    compiled program (``chunk_batch``: at most ``MAX_LANES_PER_DEVICE`` variants per device; one
    call for most batches). ``devices``: the device count ``jitted`` splits a call over
    (``_compiled``); each call is padded to a multiple of it by repeating its last variant. Returns
    numpy arrays, variants in order. ``compiled``: an executable of ``jitted`` for one call
    (``benchmarks/`` times its compile apart).
    """
    threads = host_threads() if threads is None else threads
    if threads <= 1:
        parts, n = chunk_batch(params, devices)
        ex = compiled if compiled is not None else executable(jitted, parts[0], cyc)
        outs = [jax.tree_util.tree_map(np.asarray, ex(q, cyc)) for q in parts]
        return jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:n], *outs)
    parts, n = split_batch(params, threads)
    if devices > 1:
        parts = [pad_batch(q, devices) for q in parts]
    ex = compiled if compiled is not None else executable(jitted, parts[0], cyc)
    with ThreadPoolExecutor(len(parts)) as pool:
        outs = list(pool.map(lambda q: jax.block_until_ready(ex(q, cyc)), parts))
    m = -(-n // len(parts))  # variants per part before the padding to the devices
    outs = [jax.tree_util.tree_map(lambda a: np.asarray(a)[:m], o) for o in outs]
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:n], *outs)


def pad_batch(params, multiple: int):
    """``params`` (leading axis: the variants) padded to a multiple of ``multiple`` variants by
    repeating the last one."""
    n = int(np.shape(jax.tree_util.tree_leaves(params)[0])[0])
    m = -(-n // multiple) * multiple
    if m == n:
        return params
    idx = np.minimum(np.arange(m), n - 1)
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], params)


def run(arch, mech, params, cycle, options: SolverOptions = SolverOptions(), *, batched=False, threads=None):
    """Run one variant (``batched=False``) or a batch whose params leaves lead with the variant axis.

    ``cycle``: a Cycle, or CycleArrays already built (cycles padded to one shape share a program).

    A batch is split over ``batch_devices`` devices (on the CPU, one per core), in calls of at most
    ``MAX_LANES_PER_DEVICE`` variants per device (``chunk_batch``), or runs on ``threads`` host
    threads (default: ``host_threads()``, one). Returns numpy arrays (a nested dict).
    """
    cyc = cycle if isinstance(cycle, CycleArrays) else CycleArrays.for_program(cycle)
    n_out, per = program_grid(options, float(cycle.duration))
    n = int(np.shape(jax.tree_util.tree_leaves(params)[0])[0]) if batched else 1
    t = max(1, host_threads() if threads is None else threads)
    d = batch_devices(-(-n // t)) if batched and t == 1 else 1
    lanes = lanes_per_device(n, d) if t == 1 else -(-n // t)
    fn = _compiled(arch, mech, options.for_batch(lanes), n_out, per, batched, devices=d)
    if batched:
        out = call_batched(fn, params, cyc, threads, devices=d)
    else:
        out = jax.tree_util.tree_map(np.asarray, executable(fn, params, cyc)(params, cyc))
    if "series" in out:
        out["series"] = trim_series(out["series"], options, float(cycle.duration), axis=1 if batched else 0)
    return out


def run_cycles(arch, mech, params, cycles, options: SolverOptions = SolverOptions()):
    """Run one variant on several cycles in one vmapped call.

    One compilation serves them all: the cycles are padded to the same row count. ``mech`` is
    their mechanics, or a ``Union`` (mechanics/union.py) when they differ: each cycle then runs
    on its own model (``cycle.mechanics``) inside the one program, and its final state comes
    back in that model's layout. Adaptive: every cycle keeps its own output samples (its
    ``duration`` / ceil(duration / ``output_interval``)) and steps, as when run alone. Fixed:
    they share the step count of the longest, each stepping at its duration / steps (so the
    shorter ones at a smaller step than ``options.dt``, never a larger one), sampled at the same
    count of points. Returns a list of results, one per cycle, as ``run`` does.
    """
    from .mechanics import MODELS, Union

    longest = max(c.duration for c in cycles)
    n_out, per = program_grid(options, longest)
    union = isinstance(mech, Union)
    sel = [mech.index(c.mechanics) if union else 0 for c in cycles]
    stacked = CycleArrays.stack(cycles, sel, rows=program_rows(max(c.time.size for c in cycles)))
    fn = _compiled(arch, mech, options.for_batch(len(cycles)), n_out, per, False, True)
    out = jax.tree_util.tree_map(np.asarray, executable(fn, params, stacked)(params, stacked))
    results = []
    for i, c in enumerate(cycles):
        r = jax.tree_util.tree_map(lambda a, i=i: a[i], out)
        if union:
            na = r["final_state"].shape[0] - len(mech.state_names)
            own = MODELS[c.mechanics].state_names
            r["final_state"] = np.concatenate(
                [r["final_state"][:na], r["final_state"][na:][[mech.state_names.index(s) for s in own]]]
            )
            if "series" in r and c.mechanics != "switching":  # the signal only the switching model has
                r["series"].pop("travel_weight", None)
        if "series" in r:  # this cycle's samples, then its end
            r["series"] = trim_series(r["series"], options, c.duration)
        results.append(r)
    return results
