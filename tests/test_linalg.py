"""The batch-vectorised linear solve of the ROS2 step (effcompare/linalg.py) and its safeguard."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from effcompare import linalg, solver
from effcompare.mechanics import MODELS
from effcompare.params import broadcast_batch
from effcompare.solver import SolverOptions, run

from .test_vectorized import _short_static


def _solve_batch(w, b):
    return jax.jit(jax.vmap(lambda m, v: linalg.solve(linalg.factor(m), v)))(w, b)


def test_solves_like_numpy_batched_and_single():
    rng = np.random.default_rng(3)
    n, batch = 12, 40
    # W = I - gamma h J for a random J with entries of both signs and an order-10 norm
    w = np.eye(n) + 0.8 * rng.standard_normal((batch, n, n))
    b = rng.standard_normal((batch, n))
    x, ok = _solve_batch(jnp.asarray(w), jnp.asarray(b))
    ref = np.linalg.solve(w, b[..., None])[..., 0]
    assert np.all(np.asarray(ok))
    np.testing.assert_allclose(np.asarray(x), ref, rtol=1e-9, atol=1e-9)
    x1, ok1 = jax.jit(lambda m, v: linalg.solve(linalg.factor(m), v))(jnp.asarray(w[0]), jnp.asarray(b[0]))
    assert bool(ok1)
    np.testing.assert_allclose(np.asarray(x1), ref[0], rtol=1e-9, atol=1e-9)


def test_a_matrix_that_needs_row_exchanges_fails_the_check():
    """A tiny leading pivot: elimination without row exchanges loses the answer, and says so."""
    w = np.array([[[1e-17, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]], np.eye(3)])
    b = np.array([[1.0, 2.0, 3.0], [1.0, 2.0, 3.0]])
    x, ok = _solve_batch(jnp.asarray(w), jnp.asarray(b))
    assert not bool(ok[0])  # the bad lane is flagged ...
    assert bool(ok[1])  # ... and only that one
    np.testing.assert_allclose(np.asarray(x[1]), b[1], rtol=1e-15)
    zero_pivot = np.array([[[0.0, 1.0], [1.0, 0.0]]])
    _, ok = _solve_batch(jnp.asarray(zero_pivot), jnp.ones((1, 2)))
    assert not bool(ok[0])


def test_single_precision_check_scales_with_eps():
    """In float32 (the benchmark's experimental knob) the check accepts a well-conditioned solve at
    its precision, where float64's 1e-10 would reject every one, and still flags a lost pivot."""
    rng = np.random.default_rng(5)
    n, batch = 12, 40
    w = np.eye(n) + 0.3 * rng.standard_normal((batch, n, n))
    b = rng.standard_normal((batch, n))
    x, ok = _solve_batch(jnp.asarray(w, jnp.float32), jnp.asarray(b, jnp.float32))
    assert x.dtype == jnp.float32
    ref = np.linalg.solve(w, b[..., None])[..., 0]
    cond = np.linalg.cond(w)
    assert np.all(np.asarray(ok))
    err = np.max(np.abs(np.asarray(x) - ref), axis=1) / np.max(np.abs(ref), axis=1)
    assert np.all(err <= 1e-5 * cond)
    bad = np.array([[[1e-9, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 1.0]]])
    _, ok = _solve_batch(jnp.asarray(bad, jnp.float32), jnp.asarray([[1.0, 2.0, 3.0]], jnp.float32))
    assert not bool(ok[0])


def _batch(ps):
    disp = np.array([14.0, 20.0, 26.0]) * 1e-6 / (2 * np.pi)
    batch, _ = broadcast_batch(ps.tree(), {"pump.displacement": disp})
    return batch


@pytest.fixture(scope="module")
def lapack_run(dc_pump):
    """Three pump sizes on the first second of static_loading, LAPACK's pivoted LU."""
    arch, ps = dc_pump
    cyc = _short_static(1.0)
    out = run(arch, MODELS[cyc.mechanics], _batch(ps), cyc, SolverOptions(record=False, linear_solver="lapack"),
              batched=True)
    return cyc, out


def test_lanes_solver_equals_lapack_in_a_simulation(dc_pump, lapack_run):
    """Same steps, same energies (to rounding): the solve changes the speed, not the answer."""
    arch, ps = dc_pump
    cyc, lapack = lapack_run
    mech = MODELS[cyc.mechanics]
    lanes = run(arch, mech, _batch(ps), cyc, SolverOptions(record=False, linear_solver="lanes"), batched=True)
    for k in ("steps", "rejected"):
        np.testing.assert_array_equal(lanes["solver"][k], lapack["solver"][k])
        assert np.all(lapack["solver"][k] >= 0) and lapack["solver"][k].dtype.kind == "i"
    assert np.all(lanes["solver"]["rejected"] > 0)  # the ramp's corners make the controller reject some
    assert np.all(lanes["solver"]["lu_rejections"] == 0) and np.all(lapack["solver"]["lu_rejections"] == 0)
    for k, v in lapack["integrals"].items():
        np.testing.assert_allclose(
            lanes["integrals"][k], v, rtol=1e-9, atol=1e-9 * np.max(np.abs(lapack["integrals"]["shaft"]))
        )


def test_failed_solves_reject_and_shrink_the_step(dc_pump, lapack_run, monkeypatch):
    """Every solve failing its check (tolerance < 0): each attempt above dt_min is rejected and
    quartered, counted in lu_rejections; at dt_min the step is taken and the run completes."""
    arch, ps = dc_pump
    cyc, ref = lapack_run
    mech = MODELS[cyc.mechanics]
    monkeypatch.setattr(linalg, "BACKWARD_ERROR_TOL", -1.0)
    solver.clear_programs()
    try:
        opts = SolverOptions(record=False, linear_solver="lanes", dt_min=2e-4)
        out = run(arch, mech, _batch(ps), cyc, opts, batched=True)
    finally:
        solver.clear_programs()
    st = out["solver"]
    assert np.all(out["finite"])
    assert np.all(st["lu_rejections"] > 0)
    assert np.all(st["max_step"] <= 2e-4 + 1e-12)
    np.testing.assert_allclose(out["integrals"]["shaft"], ref["integrals"]["shaft"], rtol=5e-3)


def test_auto_picks_lanes_for_large_batches_only():
    o = SolverOptions()
    assert o.linear_solver == "auto"
    assert o.for_batch(solver.LANES_MIN_BATCH).linear_solver == "lanes"
    assert o.for_batch(solver.LANES_MIN_BATCH - 1).linear_solver == "lapack"
    assert SolverOptions(linear_solver="lapack").for_batch(10**6).linear_solver == "lapack"
    with pytest.raises(ValueError):
        SolverOptions(linear_solver="cholesky")
    assert dataclasses.replace(o, method="fixed").describe()["method"].startswith("ROS2")
