"""The Jacobian's structural pattern (effcompare/sparsity.py) and the Jacobian with one tangent per colour.

The pattern must hold every entry the Jacobian can have (an entry missing from it would be set
to zero in the step's Jacobian); it is checked against ``jax.jacfwd`` at states scattered around
each model's operating point, and the compressed Jacobian against the full one.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from effcompare import sparsity
from effcompare.architectures.registry import resolve_architecture
from effcompare.cycles import resolve_cycle
from effcompare.mechanics import MODELS
from effcompare.solver import (
    CycleArrays,
    SolverOptions,
    _system,
    inputs_at,
    model_initial_state,
    model_state_scale,
    run,
)
from effcompare.solver import jit as solver_jit


def _pattern_str(p):
    return ["".join("x" if v else "." for v in row) for row in np.asarray(p)]


def test_pattern_follows_elements_through_slices_selects_and_table_lookups():
    table_t = jnp.linspace(0.0, 1.0, 11)
    table_v = jnp.linspace(0.0, 2.0, 11) ** 2

    def f(x):
        a, b, c, d = x[0], x[1], x[2], x[3]
        sel = jnp.where(c > 0.0, a * b, 2.0 * a)  # the predicate (on c) carries no derivative
        i = jnp.clip(jnp.searchsorted(table_t, d), 1, 10)  # an index: no derivative either
        look = table_v[i] + (d - table_t[i - 1])  # the table's values are constants
        lin = jnp.concatenate([x[1:3] * 2.0, jnp.ones(1)])
        return jnp.stack([sel, look, lin[0], lin[1], lin[2], jnp.floor(a) + 0.0 * c])

    p = sparsity.jacobian_pattern(f, jnp.zeros(4))
    assert _pattern_str(p) == ["xx..", "...x", ".x..", "..x.", "....", "..x."]


def test_pattern_is_conservative_where_no_rule_is_known():
    def f(x):
        y = jax.lax.fori_loop(0, 3, lambda i, v: v * 0.5, x[:2])  # a loop: everything in, everything out
        m = jnp.array([[2.0, 0.0], [0.0, 3.0]])
        z = jnp.linalg.solve(m, x[2:4])
        return jnp.concatenate([y, z, x[4:5]])

    assert _pattern_str(sparsity.jacobian_pattern(f, jnp.ones(5))) == ["xx...", "xx...", "..xx.", "..xx.", "....x"]


def test_updates_and_scatters_at_traced_indices_keep_the_updates_dependencies():
    def f(x):
        i = jnp.clip(jnp.floor(x[2]).astype(jnp.int32), 0, 1)
        a = jax.lax.dynamic_update_slice(jnp.zeros(2), x[0:1] * x[1], (i,))
        b = jnp.zeros(2).at[i].add(x[3])
        return jnp.concatenate([a, b])

    x = jnp.array([2.0, 3.0, 0.0, 1.0])
    pattern = sparsity.jacobian_pattern(f, x)
    assert not np.any((np.asarray(jax.jacfwd(f)(x)) != 0.0) & ~pattern)
    assert _pattern_str(pattern) == ["xx..", "xx..", "...x", "...x"]


def test_colouring_shares_no_row_and_finds_the_fewest():
    rng = np.random.default_rng(3)
    for _ in range(30):
        p = rng.random((9, 9)) < 0.25
        colour = sparsity.colouring(p)
        for c in range(colour.max() + 1):
            cols = p[:, colour == c]
            assert np.all(cols.sum(axis=1) <= 1)
        assert colour.max() + 1 >= p.sum(axis=1).max()  # the lower bound: a row's columns all differ
    # an odd cycle of columns (each pair of neighbours shares a row): 3 colours, not 2
    p = np.zeros((5, 5), dtype=bool)
    for i in range(5):
        p[i, i] = p[i, (i + 1) % 5] = True
    assert sparsity.colouring(p).max() + 1 == 3
    assert sparsity.colouring(np.eye(6, dtype=bool)).max() + 1 == 1


CASES = [("dc_pump", "static_loading"), ("valve_hydrostatic", "lane_change_20kmh"), ("electric", "load_and_carry")]


@pytest.mark.parametrize("arch_name,cycle_name", CASES)
def test_model_pattern_holds_every_entry_and_the_compressed_jacobian_is_the_full_one(arch_name, cycle_name):
    arch, ps = resolve_architecture(arch_name)
    cyc = resolve_cycle(cycle_name)
    mech = MODELS[cyc.mechanics]
    p, ca = ps.tree(), CycleArrays.from_cycle(cyc)
    inp0 = inputs_at(ca, jnp.asarray(0.0), p, mech)
    y0 = model_initial_state(arch, mech, p, inp0)
    scale = jnp.asarray(model_state_scale(arch, mech))

    def rhs(z, p, ca):
        dy, _ = _system(arch, mech, p, ca)(z[:-1] * scale, z[-1])
        return jnp.concatenate([dy / scale, jnp.ones(1)])

    z0 = jnp.concatenate([y0 / scale, jnp.zeros(1)])
    pattern = sparsity.jacobian_pattern(rhs, z0, p, ca)
    n = y0.shape[0]
    rng = np.random.default_rng(0)
    spread = rng.choice([0.01, 0.1, 1.0, 3.0], size=(600, 1))
    zs = np.concatenate([np.asarray(z0[:-1]) + rng.normal(size=(600, n)) * spread,
                         rng.uniform(0.0, float(cyc.duration), (600, 1))], axis=1)
    colours = []  # the colour count of the compressed Jacobian (``jac.colours``)

    def both(zs, p, ca):
        """The full and the compressed Jacobian at every point, in one program compiled as the
        solver compiles its own (``solver.jit``), the parameters and cycle as its arguments."""
        g = lambda z: (rhs(z, p, ca), None)  # noqa: E731
        jac = sparsity.jacfwd(g, pattern)
        colours.append(jac.colours)
        full = jax.vmap(lambda z: jax.jacfwd(g, has_aux=True)(z)[0])(zs)
        return full, jax.vmap(lambda z: jac(z)[0])(zs)

    full, compressed = (np.asarray(a) for a in solver_jit(both)(jnp.asarray(zs), p, ca))
    seen = np.any(full != 0.0, axis=0)
    assert not np.any(seen & ~pattern), "an entry of the Jacobian is outside the structural pattern"
    assert colours[0] <= pattern.shape[1]
    if arch_name != "electric":  # (electric on the switching mechanics: 8 colours of 8 columns)
        assert colours[0] < pattern.shape[1]  # fewer tangents than columns: the point of it
    # the same Jacobian: each entry to rounding of its row's largest entry (shared tangents
    # reorder the sums of the forward-mode products, nothing more)
    rowmax = np.max(np.abs(full), axis=2, keepdims=True)
    assert np.all(np.abs(compressed - full) <= 1e-12 * np.maximum(rowmax, 1e-300))


def test_simulation_with_the_compressed_jacobian_matches_the_full_one():
    arch, ps = resolve_architecture("dc_pump")
    cyc = resolve_cycle("lane_change_20kmh")
    mech = MODELS[cyc.mechanics]
    a = run(arch, mech, ps.tree(), cyc, SolverOptions(record=False))
    b = run(arch, mech, ps.tree(), cyc, SolverOptions(record=False, sparse_jacobian=False))
    # the Jacobians differ at rounding, so an accept decision could flip (then the error-control
    # level, ~1e-5, would show); on this case the steps are the same
    assert int(a["solver"]["steps"]) == int(b["solver"]["steps"])
    for k, v in a["integrals"].items():
        np.testing.assert_allclose(v, b["integrals"][k], rtol=1e-9, atol=1e-9, err_msg=k)
