"""Small dense linear solves for the Rosenbrock step, laid out for a batch of design variants.

The adaptive step factors one n x n matrix W = I - gamma h J per variant and solves with it
six times (RODAS4, the default; ROS2 twice, RODAS3 four times; n = 4 to 15). Under ``jax.vmap`` XLA's CPU LU (LAPACK
getrf called once per matrix, then a gather for the permutation and two batched triangular
solves) cost about 4 us per variant and step, more than the Jacobian (benchmarks/README.md). Here the batch axis is moved last, so that
every matrix entry is one vector over the variants: the elimination is n - 1 masked rank-one
updates of the whole (n, n, variants) array, the substitutions n^2 vector multiply-adds
(factor and four solves 2.1 us per variant at n = 12, N = 256; 3.9 us with the elimination as
n^3/3 separate scalar operations, which XLA fused into many small loops). The factors stay that
way: every entry of the LU and of W is its own vector over the variants, which the solves read in
place, and the residual check's norms are chains of elementwise maxima (session 10: XLA's
per-kernel profile of a dc_pump sweep at N = 1024 put the transposes and reductions of the
earlier layout at 2.7 us of an attempt's ~10 us of thread time; 6-9 % off the sweep's run time).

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

import functools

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


def _entries(a):
    """The n x n entries of ``a`` (n, n, *lanes) as nested tuples of arrays over the lanes."""
    n = a.shape[0]
    return tuple(tuple(a[i, j] for j in range(n)) for i in range(n))


def _max(xs):
    """Elementwise maximum of a sequence of arrays: over the entries of a vector held as one array
    per entry, an explicit chain of maxima (``jnp.max`` over the entry axis of an (n, lanes) array
    was a reduction kernel of its own, 0.1 us per variant for a maximum over 11 numbers)."""
    return functools.reduce(jnp.maximum, xs)


def _substitute(lu, b):
    """x with L U x = b, entry by entry: ``lu`` nested tuples and ``b`` a list of arrays over the
    lanes (n^2 vector multiply-adds; the column-wise masked form, as in ``_factor``, was 2.5x
    slower here). Returns x as a list."""
    n = len(b)
    y = list(b)
    for i in range(1, n):
        s = y[i]
        for j in range(i):
            s = s - lu[i][j] * y[j]
        y[i] = s
    for i in range(n - 1, -1, -1):
        s = y[i]
        for j in range(i + 1, n):
            s = s - lu[i][j] * y[j]
        y[i] = s / lu[i][i]
    return y


def _factors(w):
    """(LU entries, W entries, ||W||_inf) of w (n, n, *lanes): what ``solve`` needs, computed once
    per matrix (the norm was recomputed by each of the six solves)."""
    we = _entries(w)
    w_norm = _max([sum(jnp.abs(x) for x in row) for row in we])
    return _entries(_factor(w)), we, w_norm


def _solve_entries(factors, b):
    """x with W x = b, entry by entry (``b`` a list of n arrays over the lanes). Returns (x as a
    list, ok): the residual r = b - W x of each lane checked against
    tol (||W||_inf ||x||_inf + ||b||_inf)."""
    lu, we, w_norm = factors
    x = _substitute(lu, b)
    n = len(b)
    r = [b[i] - sum(we[i][j] * x[j] for j in range(n)) for i in range(n)]
    xa, ba, ra = (_max([jnp.abs(v) for v in vs]) for vs in (x, b, r))
    bound = _residual_tol(x[0].dtype) * (w_norm * xa + ba)
    return x, ra <= bound


@custom_vmap
def factor(w):
    """Factors of the n x n matrix ``w`` for ``solve`` (a pytree: the LU's and ``w``'s entries, one
    array each, and ``w``'s norm for the residual check)."""
    return _factors(w)


@factor.def_vmap
def _factor_vmap(axis_size, in_batched, w):
    (batched,) = in_batched
    if not batched:
        out = factor(w)
        return out, jax.tree_util.tree_map(lambda _: False, out)
    # The elimination runs with the variants last, and its result stays that way: each entry of
    # the factors is its own vector over the variants, batched along its only axis, which the
    # solves read in place. Until session 10 the factors went back variant-first as two (n, n)
    # matrices per variant and each of the six solves of a step moved them variants-last again.
    out = _factors(jnp.moveaxis(w, 0, -1))
    return out, jax.tree_util.tree_map(lambda _: True, out)


@custom_vmap
def solve(factors, b):
    """(x, ok): x solves W x = b; ok is false where the residual check failed (or W, b not finite)."""
    x, ok = _solve_entries(factors, [b[i] for i in range(b.shape[0])])
    return jnp.stack(x), ok


@solve.def_vmap
def _solve_vmap(axis_size, in_batched, factors, b):
    f_b, b_b = in_batched
    factors = jax.tree_util.tree_map(
        lambda a, bt: a if bt else jnp.broadcast_to(a, (axis_size,) + jnp.shape(a)), factors, f_b
    )
    if not b_b:
        b = jnp.broadcast_to(b, (axis_size,) + b.shape)
    x, ok = _solve_entries(factors, [b[:, i] for i in range(b.shape[1])])
    return (jnp.stack(x, axis=-1), ok), (True, True)
