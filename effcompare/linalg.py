"""Small dense linear solves for the Rosenbrock step, laid out for a batch of design variants.

The adaptive step factors one n x n matrix W = I - gamma h J per variant and solves with it
six times (RODAS4, the default; ROS2 twice, RODAS3 four times; n = 4 to 15). Under ``jax.vmap``
XLA's CPU LU (LAPACK getrf called once per matrix, then a gather for the permutation and two
batched triangular solves) costs about 4 us per variant and step, more than the Jacobian
(docs/solver.md). Here the batch axis is moved last, so that every matrix entry is one vector
over the variants: the elimination is n - 1 masked rank-one updates of the whole (n, n, variants)
array, the substitutions n^2 vector multiply-adds (factor and four solves 2.1 us per variant at
n = 12, N = 256; 3.9 us with the elimination as n^3/3 separate scalar operations, which XLA
fuses into many small loops). The factors stay that way: every entry of the LU is its own vector
over the variants, which the solves read in place, and the norms are chains of elementwise
maxima (factors kept variant-first, as LAPACK's are, would be transposed variants-last again in
every solve: in a per-kernel profile of a dc_pump sweep at N = 1024 those transposes and
reductions took 2.7 us of an attempt's ~10 us of thread time).

Elimination without row exchanges. W = I - gamma h J on the scaled state is close to the identity
for small steps and dominated by its diagonal where the hydraulic nodes are stiff, but nothing
guarantees that for every parameter set and step; so every factorisation is checked. The computed
solution of L U x = b satisfies (W + dW) x = b with |dW| <= gamma_3n |L| |U| (Higham, Accuracy and
Stability of Numerical Algorithms, 2nd ed., Theorem 9.4; gamma_k = k u / (1 - k u), u the unit
roundoff), so ||dW||_inf <= gamma_3n || |L| |U| ||_inf for EVERY right-hand side, and
|| |L| |U| ||_inf is the largest entry of |L| (|U| 1): two triangular products with the ones
vector, n^2 multiply-adds once per factorisation. A variant whose bound exceeds
``BACKWARD_ERROR_TOL`` ||W||_inf (1e-10: the growth || |L||U| || / ||W|| may reach ~2.7e4 at n = 11),
or whose factors are not finite, rejects the step and retries with a quarter of it (``simulate``):
as h -> 0, W -> I, and for gamma h ||J|| < 1/2 W is diagonally dominant, where elimination without
row exchanges is backward stable. The retries are counted per variant (``solver.lu_rejections``).
Why one check per factorisation and not a residual check per solve (b - W x against the same
1e-10, n^2 more multiply-adds per solve): in a dc_pump sweep profile such a check cost two thirds
of a stage's evaluation of the model.

Not differentiable in reverse mode (``custom_vmap``); the fixed-step method, which
``size --refine`` differentiates, keeps ``jax.scipy.linalg``.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap

# the LU's entries (one array over the lanes each, row by row) and the backward-error check
Factors = tuple[list[list[jax.Array]], jax.Array]

BACKWARD_ERROR_TOL = 1e-10  # the relative (normwise) backward error accepted from the elimination


def _growth_limit(dtype, n: int) -> float:
    """The largest || |L| |U| ||_inf / ||W||_inf accepted: BACKWARD_ERROR_TOL / gamma_3n in float64
    (2.7e4 at n = 11). In a coarser precision (float32: the experimental single-precision knob of
    benchmarks/bench_sweep.py) 1e-10 is below the roundoff; there the tolerance is 2^-10
    (1e-3, 8,000 float32 roundoffs, a growth of 450 at n = 12): the unpivoted growth of
    well-conditioned matrices reaches ~100 (tests/test_linalg.py's random W = I + 0.3 N(0, 1):
    up to 110), and 64 eps (a per-solve residual tolerance in float32) would allow a growth
    of 4."""
    u = float(jnp.finfo(dtype).eps) / 2.0
    gamma = 3 * n * u / (1.0 - 3 * n * u)
    tol = BACKWARD_ERROR_TOL if jnp.dtype(dtype) == jnp.float64 else 2.0**-10
    return tol / gamma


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
    """(LU entries, ok) of w (n, n, *lanes): the factors ``solve`` reads, and whether every solve
    with them is backward stable to BACKWARD_ERROR_TOL (module docstring): the largest entry of
    |L| (|U| 1) against ||W||_inf, computed once per matrix."""
    n = w.shape[0]
    we = _entries(w)
    w_norm = _max([sum(jnp.abs(x) for x in row) for row in we])
    lu = _entries(_factor(w))
    u1 = [sum(jnp.abs(lu[i][j]) for j in range(i, n)) for i in range(n)]  # |U| 1
    lu1 = [u1[i] + sum(jnp.abs(lu[i][j]) * u1[j] for j in range(i)) for i in range(n)]  # |L| |U| 1 (L unit lower)
    bound = _max(lu1)
    ok = jnp.isfinite(bound) & (bound <= _growth_limit(w.dtype, n) * w_norm)
    return lu, ok


def _solve_entries(factors, b):
    """x with W x = b, entry by entry (``b`` a list of n arrays over the lanes). Returns (x as a
    list, ok): the factorisation's check (``_factors``), which holds for every right-hand side."""
    lu, ok = factors
    return _substitute(lu, b), ok


@custom_vmap
def factor(w: jax.Array) -> Factors:
    """Factors of the n x n matrix ``w`` for ``solve`` (a pytree: the LU's entries, one array each,
    and the factorisation's backward-error check)."""
    return _factors(w)


@factor.def_vmap
def _factor_vmap(axis_size, in_batched, w):
    (batched,) = in_batched
    if not batched:
        out = factor(w)
        return out, jax.tree_util.tree_map(lambda _: False, out)
    # The elimination runs with the variants last, and its result stays that way: each entry of
    # the factors is its own vector over the variants, batched along its only axis, which the
    # solves read in place. Returning them variant-first (two (n, n) matrices per variant) would
    # make each of the six solves of a step move them variants-last again.
    out = _factors(jnp.moveaxis(w, 0, -1))
    return out, jax.tree_util.tree_map(lambda _: True, out)


@custom_vmap
def solve(factors: Factors, b: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(x, ok): x solves W x = b; ok is false where the factorisation failed its backward-error
    check (or W is not finite)."""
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
