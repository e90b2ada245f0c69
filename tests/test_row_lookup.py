"""The cycle table's row lookup (solver.row_lookup / row_index): the binary search's answer, in O(1)."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from effcompare.architectures.registry import resolve_architecture
from effcompare.cycles import builtin_cycles, resolve_cycle
from effcompare.mechanics import MODELS
from effcompare.solver import ROW_LOOKUP_CORRECTIONS, CycleArrays, inputs_at, row_index, row_lookup


def _probe_times(t, rng):
    """Every row, the floats either side of it, random times over the table and past both ends."""
    return np.concatenate([t, np.nextafter(t, -np.inf), np.nextafter(t, np.inf),
                           rng.uniform(-1.0, t[-1] + 2.0, 5000), [-5.0, -0.02, t[-1] + 1e6]])


def _index(cyc, xs):
    return np.asarray(jax.jit(jax.vmap(lambda x: row_index(cyc, x)))(jnp.asarray(xs)))


def _searchsorted(t, xs):
    # XLA's own binary search (numpy's differs on subnormals, which XLA's CPU flushes to zero)
    return np.asarray(jax.jit(jax.vmap(lambda x: jnp.searchsorted(jnp.asarray(t), x, side="right")))(jnp.asarray(xs)))


@pytest.mark.parametrize("pad", [0, 37])
def test_lookup_equals_the_binary_search_on_every_builtin_cycle(pad):
    rng = np.random.default_rng(7)
    for name in builtin_cycles():
        c = resolve_cycle(name)
        cyc = CycleArrays.from_cycle(c, c.time.size + pad if pad else None)
        assert cyc.bins is not None, name
        t = np.asarray(cyc.time)
        xs = _probe_times(t, rng)
        np.testing.assert_array_equal(_index(cyc, xs), _searchsorted(t, xs), err_msg=name)


def test_bunched_rows_fall_back_to_the_binary_search_and_odd_spacing_still_matches():
    rng = np.random.default_rng(11)
    # rows at very different spacings: 1 ms steps among 1 s holds (a bin per ~3 ms)
    t = np.concatenate([[0.0, 1.0, 1.001, 1.002, 1.003, 3.0], 3.0 + np.cumsum(rng.uniform(0.01, 0.5, 40))])
    bins, rate = row_lookup(t)
    assert bins is not None and rate > 0
    cyc = dataclasses.replace(
        CycleArrays(*(jnp.asarray(t),) * 6, jnp.asarray(t[-1])), bins=jnp.asarray(bins), bin_rate=jnp.asarray(rate)
    )
    xs = _probe_times(t, rng)
    np.testing.assert_array_equal(_index(cyc, xs), _searchsorted(t, xs))
    # more rows at one time than a bin may hold, or rows closer than the bins allow: no lookup
    assert row_lookup(np.array([0.0, 1.0, 1.0, 1.0, 1.0, 2.0]))[0] is None
    assert row_lookup(np.concatenate([[0.0], 1.0 + 1e-9 * np.arange(5), [100.0]]))[0] is None
    assert ROW_LOOKUP_CORRECTIONS >= 1


def test_inputs_through_the_lookup_are_the_binary_searchs_bitwise():
    arch, ps = resolve_architecture("dc_pump")
    p = ps.tree()
    rng = np.random.default_rng(2)
    for name in ("static_loading", "load_and_carry"):
        c = resolve_cycle(name)
        mech = MODELS[c.mechanics]
        fast, plain = CycleArrays.from_cycle(c), CycleArrays.from_cycle(c, bins=None)
        assert fast.bins is not None and plain.bins is None
        xs = jnp.asarray(_probe_times(np.asarray(fast.time), rng))
        a = jax.jit(jax.vmap(lambda x, c=fast, m=mech: inputs_at(c, x, p, m)))(xs)
        b = jax.jit(jax.vmap(lambda x, c=plain, m=mech: inputs_at(c, x, p, m)))(xs)
        for u, v in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(u), np.asarray(v), err_msg=name)


def test_stacked_cycles_share_one_lookup_shape():
    cycles = [resolve_cycle(n) for n in ("static_loading", "lane_change_20kmh", "load_and_carry")]
    stacked = CycleArrays.stack(cycles)
    assert stacked.bins.shape[0] == 3 and stacked.time.shape[0] == 3
    rng = np.random.default_rng(4)
    for k in range(3):
        one = jax.tree_util.tree_map(lambda a, k=k: a[k], stacked)
        t = np.asarray(one.time)
        xs = _probe_times(t, rng)
        np.testing.assert_array_equal(_index(one, xs), _searchsorted(t, xs))
