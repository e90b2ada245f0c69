"""The controllers' command rate (``solver.command_rate``) and the pieces of the reference solve.

The command itself is the cycle table's linear interpolation (results contract); the rate a
controller with ``control.rate_window`` w sees is the command's change over its last w seconds,
which is continuous across the rows, where the table's slope jumps.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from effcompare.architectures.registry import resolve_architecture
from effcompare.cycles import resolve_cycle
from effcompare.solver import TABLE_RATE_WINDOW, CycleArrays, SolverOptions, command_rate, table_rate
from tests.reference import _piece, pieces, rate_window


def _ramp_table():
    """Hold, a 20 ms-row corner, a straight ramp, a hold: slopes 0, 10, 20, 20, 20, 20, 0 deg/s."""
    t = np.array([0.0, 1.0, 1.02, 1.04, 1.06, 1.08, 1.5, 2.5])
    cmd = np.radians(np.array([0.0, 0.0, 0.2, 0.6, 1.0, 1.4, 9.8, 9.8]))
    z = np.zeros_like(t)
    return CycleArrays(jnp.asarray(t), jnp.asarray(cmd), jnp.asarray(z), jnp.asarray(z + 150.0),
                       jnp.asarray(z), jnp.asarray(z + np.nan), jnp.asarray(2.5))


# jitted once (as the simulation runs it: inside a program, the window traced); called point by point
_windowed_rate = jax.jit(command_rate)
_table_rate = jax.jit(lambda cyc, t: command_rate(cyc, t, None))


def _rate(cyc, t, w):
    if w is None:
        return np.degrees(np.asarray([_table_rate(cyc, jnp.asarray(float(x))) for x in np.atleast_1d(t)]))
    w = jnp.asarray(float(w))
    return np.degrees(np.asarray([_windowed_rate(cyc, jnp.asarray(float(x)), w) for x in np.atleast_1d(t)]))


def test_window_rate_is_the_slope_on_straight_stretches_and_continuous_across_rows():
    cyc, w = _ramp_table(), 0.02
    # on a straight stretch at least w past its first row: the table's slope
    np.testing.assert_allclose(_rate(cyc, [0.5, 1.2, 1.4, 2.0], w), [0.0, 20.0, 20.0, 0.0], atol=1e-9)
    # the window is the command's change over the last w: (cmd(t) - cmd(t - w)) / w
    t = 1.03
    expect = np.degrees((np.interp(t, cyc.time, cyc.cmd) - np.interp(t - w, cyc.time, cyc.cmd)) / w)
    np.testing.assert_allclose(_rate(cyc, t, w), expect, rtol=1e-12)
    # continuous at every row where the slope jumps (by 10 deg/s at 1.0 and 1.02, by 20 at 1.5)
    for row in (1.0, 1.02, 1.5):
        lo, hi = _rate(cyc, [row - 1e-9, row + 1e-9], w)
        assert abs(hi - lo) < 1e-4, (row, lo, hi)
        lo_s, hi_s = _rate(cyc, [row - 1e-9, row + 1e-9], None)
        assert abs(hi_s - lo_s) > 9.0, (row, lo_s, hi_s)  # the table's slope: a staircase
    # across the hold -> ramp row it ramps within w, never past the neighbouring slopes
    r = _rate(cyc, np.linspace(0.9, 1.6, 701), w)
    assert r.min() >= -1e-9 and r.max() <= 20.0 + 1e-9


_column_rate = jax.jit(lambda cyc, values, t: table_rate(cyc, values, t))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_table_rate_of_a_random_table_is_continuous_and_the_slope_on_straight_stretches(seed):
    """The vehicle's acceleration and the set point's rate (solver.table_rate): on a random
    piecewise-linear column, the slope wherever the last 20 ms lie in one segment, the mean
    slope over the last 20 ms everywhere, and continuous at every row where the slope jumps."""
    rng = np.random.default_rng(seed)
    print("seed", seed)
    t = np.concatenate([[0.0], np.cumsum(rng.uniform(0.005, 0.2, 40))])
    v = np.cumsum(rng.normal(0.0, 1.0, t.size))
    z = np.zeros_like(t)
    cyc = CycleArrays(jnp.asarray(t), jnp.asarray(z), jnp.asarray(v), jnp.asarray(z + 150.0),
                      jnp.asarray(z), jnp.asarray(z + np.nan), jnp.asarray(t[-1]))
    values, w = jnp.asarray(v), TABLE_RATE_WINDOW

    def rate(x):
        return float(_column_rate(cyc, values, jnp.asarray(float(x))))

    x = rng.uniform(w, t[-1], 200)
    mean_slope = (np.interp(x, t, v) - np.interp(x - w, t, v)) / w
    np.testing.assert_allclose([rate(xi) for xi in x], mean_slope, rtol=1e-9, atol=1e-9)
    slopes = np.diff(v) / np.diff(t)
    for k in range(1, t.size - 1):
        if t[k] - t[k - 1] > w:  # the last 20 ms before row k in segment k - 1: its slope
            assert rate(t[k] - 1e-6) == pytest.approx(slopes[k - 1], rel=1e-6, abs=1e-6)
        jump = abs(rate(t[k] + 1e-9) - rate(t[k] - 1e-9))
        assert jump < 1e-6 * (1.0 + np.max(np.abs(slopes))), (t[k], jump)


def test_window_zero_is_the_tables_slope():
    cyc = _ramp_table()
    t = np.linspace(0.0, 2.5, 251)
    np.testing.assert_array_equal(_rate(cyc, t, jnp.asarray(0.0)), _rate(cyc, t, None))


def test_architectures_with_a_rate_window_cross_the_rows_the_others_land():
    opts = SolverOptions()
    for name, window in (("dc_pump", 0.02), ("electric", 0.02), ("valve_hydrostatic", None)):
        _, ps = resolve_architecture(name)
        p = ps.tree()
        assert rate_window(p) == (None if window is None else pytest.approx(window)), name
        assert opts.lands_on_rows(p) is (window is None), name
        assert SolverOptions(land_on_rows=True).lands_on_rows(p) is True
        assert SolverOptions(land_on_rows=False).lands_on_rows(p) is False


@pytest.mark.parametrize("window", [0.02, 0.005, None])
def test_reference_pieces_split_at_rows_and_rows_plus_window(window):
    cyc = CycleArrays.from_cycle(resolve_cycle("static_loading"))
    t = np.asarray(cyc.time)
    split = pieces(cyc, window)
    starts = np.array([a for a, _, _ in split] + [split[-1][1]])
    assert np.all(np.diff(starts) > 0) and starts[0] == 0.0 and starts[-1] == pytest.approx(float(cyc.duration))
    # every row, every row + the table rates' window (solver.table_rate) and every row + the
    # command rate's window inside the cycle is a break (within the merge distance), and no other
    kinks = [t] + [t[t + w < float(cyc.duration)] + w for w in {TABLE_RATE_WINDOW, window} if w]
    for x in np.concatenate(kinks):
        assert np.min(np.abs(starts - x)) <= 1e-9, x
    expected = np.unique(np.round(np.concatenate(kinks), 9))
    assert starts.size == expected[expected <= float(cyc.duration) + 1e-9].size
    # each piece's segment holds the piece
    for a, b, k in split:
        assert t[k] - 1e-9 <= a and b <= t[k + 1] + 1e-9


def test_reference_piece_is_the_cycle_up_to_its_segment_end_and_continues_its_line():
    cyc = CycleArrays.from_cycle(resolve_cycle("static_loading"))
    t = np.asarray(cyc.time)
    k = 30
    pc = _piece(cyc, k)
    np.testing.assert_array_equal(np.asarray(pc.time), t)
    np.testing.assert_array_equal(np.asarray(pc.cmd)[: k + 2], np.asarray(cyc.cmd)[: k + 2])
    slope = (cyc.cmd[k + 1] - cyc.cmd[k]) / (t[k + 1] - t[k])
    np.testing.assert_allclose(np.diff(np.asarray(pc.cmd)[k:]) / np.diff(t[k:]), float(slope), rtol=1e-9, atol=1e-12)
    # the windowed rate inside the segment is the full cycle's (it looks back, never ahead)
    for x in np.linspace(t[k], t[k + 1], 7):
        assert float(command_rate(pc, jnp.asarray(x), 0.02)) == pytest.approx(
            float(command_rate(cyc, jnp.asarray(x), 0.02)), abs=1e-12
        )


def test_window_zero_lands_on_the_rows_again():
    """The automatic row landing goes by the window's value: rate_window = 0 (the staircase) lands
    the steps on the rows, as land_on_rows=True does, where the default window crosses them."""
    from effcompare.mechanics import MODELS
    from effcompare.solver import run
    from tests.reference import truncate_cycle

    arch, ps = resolve_architecture("dc_pump")
    cycle = truncate_cycle(resolve_cycle("static_loading"), 1.5)  # the first ramp's rounded corner
    mech = MODELS[cycle.mechanics]
    p0 = ps.with_overrides({"control.rate_window": 0.0}, where="si").tree()
    assert SolverOptions().lands_on_rows(p0) is True
    auto = run(arch, mech, p0, cycle, SolverOptions(record=False))
    rows = run(arch, mech, p0, cycle, SolverOptions(record=False, land_on_rows=True))
    cross = run(arch, mech, p0, cycle, SolverOptions(record=False, land_on_rows=False))
    for k in ("steps", "rejected"):
        assert int(auto["solver"][k]) == int(rows["solver"][k]), k
    np.testing.assert_allclose(float(auto["integrals"]["shaft"]), float(rows["integrals"]["shaft"]), rtol=1e-12)
    assert int(cross["solver"]["steps"]) != int(rows["solver"]["steps"])
    # batched (the window traced, decided per variant): the 0 variant steps as with land_on_rows=True,
    # the 20 ms one as with land_on_rows=False (the same batch; a batch's variant and the variant
    # alone differ at rounding level, which can flip an accept decision)
    from effcompare.params import broadcast_batch

    batch, _ = broadcast_batch(ps.tree(), {"control.rate_window": np.array([0.0, 0.02])})
    runs = {k: run(arch, mech, batch, cycle, SolverOptions(record=False, land_on_rows=k), batched=True)
            for k in (None, True, False)}
    steps = {k: np.asarray(r["solver"]["steps"]) for k, r in runs.items()}
    assert steps[None][0] == steps[True][0] and steps[None][1] == steps[False][1], steps
    assert steps[True][0] != steps[False][0] and steps[True][1] != steps[False][1], steps
