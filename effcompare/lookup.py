"""A cycle as arrays for the compiled simulation, and its inputs at a time.

``CycleArrays`` holds the table (padded to the program's row count, ``program_rows``, so that
cycles of one size class share a program), ``row_index`` finds the row of a time through an index
over equal time bins (``row_lookup``), and ``inputs_at`` interpolates the commanded articulation,
speed and engine set point; ``command_rate`` is the command's rate as the controllers read it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

from .mechanics import Inputs, Mechanics

if TYPE_CHECKING:
    from collections.abc import Sequence

    from .arrays import Real
    from .cycles import Cycle
    from .paramtree import ParamTree

PROGRAM_ROWS_MIN = 512


def _bucket(n: int, floor: int) -> int:
    return max(floor, 1 << (max(int(n), 1) - 1).bit_length())

def program_rows(rows: int) -> int:
    """Cycle rows of the program for a cycle of ``rows`` rows (``CycleArrays.for_program``)."""
    return _bucket(rows, PROGRAM_ROWS_MIN)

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
    def from_cycle(
        cls, cycle: Cycle, rows: int | None = None, mechanics: int = 0, bins: int | None = 0
    ) -> CycleArrays:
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
    def for_program(cls, cycle: Cycle, mechanics: int = 0) -> CycleArrays:
        """The cycle as ``run`` passes it to a compiled program: padded to ``program_rows`` rows and
        at least as many row-lookup bins, so that cycles of one mechanics model and size class
        share one program (the padded rows lie after the cycle's end and are never reached; the
        row lookup gives the same index: the same results)."""
        rows = program_rows(cycle.time.size)
        return cls.from_cycle(cycle, rows, mechanics, bins=rows)

    @classmethod
    def stack(
        cls, cycles: Sequence[Cycle], mechanics: Sequence[int] | None = None, rows: int | None = None
    ) -> CycleArrays:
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

    def tree_flatten(self) -> tuple[tuple[Any, ...], None]:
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
    def tree_unflatten(cls, aux: None, children: Sequence[Any]) -> CycleArrays:
        return cls(*children)


ROW_LOOKUP_CORRECTIONS = 3  # rows a bin of the row lookup holds at most (row_index's steps)
ROW_LOOKUP_MAX_BINS = 1 << 16  # 256 kB of int32; a table that needs more falls back to the binary search


def row_lookup(t: np.ndarray, min_bins: int = 0) -> tuple[np.ndarray, float] | tuple[None, None]:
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


def row_index(cyc: CycleArrays, x: jax.Array) -> jax.Array:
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


# [s] the window of the rates the model takes of the cycle's speed and engine-speed columns (the
# vehicle's acceleration, the governor set point's rate): the cycles' row spacing and the
# controllers' command-rate window (``control.rate_window``, 20 ms)
TABLE_RATE_WINDOW = 0.02


def table_rate(cyc: CycleArrays, values: jax.Array, t: jax.Array, i: jax.Array | None = None,
               window: Real = TABLE_RATE_WINDOW) -> jax.Array:
    """The rate of a cycle column (``values``, one per row) at ``t``: its change over the last
    ``window`` seconds, (v(t) - v(t - window)) / window (before the first row the column is
    that row's). On a straight stretch of the table it is the slope; across a row it ramps from
    one segment's slope to the next within ``window`` (continuous, piecewise linear), and lags
    the slope by ``window`` / 2 across a corner. The slope of the linear interpolation itself is
    a staircase that jumps at every row: as the vehicle's acceleration and the set point's rate
    it would make the right-hand side jump at every row of a speed or engine-speed change, and
    the adaptive steps fall to ``dt_min`` at each (short_loading, dc_pump, no time series: 6,200
    accepted steps, 2,166 of them under 10 us, against 2,033 with the window, none below 0.2 ms).
    ``i``: t's row index (``_interp_index``), when the caller has it."""
    i = _interp_index(cyc, t) if i is None else i
    back = t - window
    return (_interp_at(i, t, cyc.time, values) - _interp_at(_interp_index(cyc, back), back, cyc.time, values)) / window


def command_rate(cyc: CycleArrays, t: jax.Array, window: Real | None, i: jax.Array | None = None) -> jax.Array:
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
    windowed = table_rate(cyc, cyc.cmd, t, i, jnp.where(window > 0.0, window, 1.0))
    return jnp.where(window > 0.0, windowed, slope)  # 0: the table's slope


def inputs_at(cyc: CycleArrays, t: jax.Array, p: ParamTree, mechanics: Mechanics) -> Inputs:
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
        acceleration=table_rate(cyc, cyc.speed, t, i),
        engine_speed=interp(cyc.engine_speed),
        base_torque=interp(cyc.base_torque),
        tire_friction=mu,
        mechanics=cyc.mechanics,
    )
