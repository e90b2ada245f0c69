"""Small dense linear solves for the Rosenbrock step, laid out for a batch of design variants.

The adaptive step factors one n x n matrix W = I - gamma h J per variant and solves with it
six times (RODAS4, the default; ROS2 twice, RODAS3 four times; n = 4 to 15). Under ``jax.vmap`` XLA's CPU LU (LAPACK
getrf called once per matrix, then a gather for the permutation and two batched triangular
solves) cost about 4 us per variant and step, more than the Jacobian (benchmarks/README.md). Here the batch axis is moved last, so that
every matrix entry is one vector over the variants: the elimination is n - 1 masked rank-one
updates of the whole (n, n, variants) array, the substitutions n^2 vector multiply-adds
(factor and four solves 2.1 us per variant at n = 12, N = 256; 3.9 us with the elimination as
n^3/3 separate scalar operations, which XLA fused into many small loops).

Elimination without row exchanges. W = I - gamma h J on the scaled state is close to the identity
for small steps and dominated by its diagonal where the hydraulic nodes are stiff, but nothing
guarantees that for every parameter set and step; so every solve is checked: the residual
r = b - W x of each variant must satisfy ||r||_inf <= 1e-10 (||W||_inf ||x||_inf + ||b||_inf), a
backward error that a partially pivoted LU also meets. A variant whose solve fails the check
rejects the step and retries with a quarter of it (``simulate``): as h -> 0, W -> I, and for
gamma h ||J|| < 1/2 W is diagonally dominant, where elimination without row exchanges is
backward stable. The retries are counted per variant (``solver.lu_rejections``).

Not differentiable in reverse mode (``custom_vmap``); the fixed-step method, which
``size --refine`` differentiates, keeps ``jax.scipy.linalg``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

RESIDUAL_TOL = 1e-10  # relative backward error accepted from the elimination without row exchanges


def _residual_tol(dtype) -> float:
    """RESIDUAL_TOL in float64 (4.5e5 eps); 64 eps in a coarser precision (float32: 7.6e-6, the
    experimental single-precision knob of benchmarks/bench_sweep.py), where 1e-10 is below eps."""
    if jnp.dtype(dtype) == jnp.float64:
        return RESIDUAL_TOL
    return 64.0 * float(jnp.finfo(dtype).eps)


def _factor(w):
    """LU without row exchanges of w (shape (n, n, *lanes)): unit-lower L below the diagonal, U on
    and above it, in one array. Written as n - 1 masked rank-one updates of the whole matrix (each
    one fused loop over n x n x lanes) rather than n^3/3 separate scalar operations: XLA fused the
    scalar form into many small loops, 2.5x slower at n = 12, N = 256 (same result to rounding)."""
    n = w.shape[0]
    idx = jnp.arange(n)
    extra = (1,) * (w.ndim - 2)
    a = w
    for k in range(n - 1):
        below = (idx > k).reshape((n,) + extra)
        right = (idx > k).reshape((1, n) + extra)
        l_k = jnp.where(below, a[:, k] / a[k, k][None], 0.0)  # column k of L (0 on and above the diagonal)
        a = a - jnp.where(right, l_k[:, None] * a[k][None, :], 0.0)
        a = a.at[:, k].set(jnp.where(below, l_k, a[:, k]))
    return a


def _substitute(lu, b):
    """x with L U x = b (lanes last), entry by entry (n^2 vector multiply-adds; the column-wise
    masked form, as in ``_factor``, was 2.5x slower here)."""
    n = lu.shape[0]
    a = [[lu[i, j] for j in range(n)] for i in range(n)]
    y = [b[i] for i in range(n)]
    for i in range(1, n):
        s = y[i]
        for j in range(i):
            s = s - a[i][j] * y[j]
        y[i] = s
    for i in range(n - 1, -1, -1):
        s = y[i]
        for j in range(i + 1, n):
            s = s - a[i][j] * y[j]
        y[i] = s / a[i][i]
    return jnp.stack(y)


def _solve_lanes(lu, w, b):
    """x with W x = b, lanes last: lu, w (n, n, *lanes), b (n, *lanes). Returns (x, ok)."""
    x = _substitute(lu, b)
    r = b - jnp.sum(w * x[None], axis=1)
    w_norm = jnp.max(jnp.sum(jnp.abs(w), axis=1), axis=0)
    bound = _residual_tol(b.dtype) * (w_norm * jnp.max(jnp.abs(x), axis=0) + jnp.max(jnp.abs(b), axis=0))
    return x, jnp.max(jnp.abs(r), axis=0) <= bound


@custom_vmap
def factor(w):
    """Factors of the n x n matrix ``w`` for ``solve`` (the LU, and ``w`` for the residual check)."""
    return _factor(w), w


@factor.def_vmap
def _factor_vmap(axis_size, in_batched, w):
    (batched,) = in_batched
    if not batched:
        return factor(w), (False, False)
    lu = _factor(jnp.moveaxis(w, 0, -1))
    return (jnp.moveaxis(lu, -1, 0), w), (True, True)


@custom_vmap
def solve(factors, b):
    """(x, ok): x solves W x = b; ok is false where the residual check failed (or W, b not finite)."""
    lu, w = factors
    return _solve_lanes(lu, w, b)


@solve.def_vmap
def _solve_vmap(axis_size, in_batched, factors, b):
    (lu_b, w_b), b_b = in_batched
    lu, w = factors

    def lanes(a, batched, nd):
        if not batched:
            a = jnp.broadcast_to(a, (axis_size,) + a.shape)
        return jnp.moveaxis(a, 0, nd)

    x, ok = _solve_lanes(lanes(lu, lu_b, 2), lanes(w, w_b, 2), lanes(b, b_b, 1))
    return (jnp.moveaxis(x, -1, 0), ok), (True, True)
