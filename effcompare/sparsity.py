"""The Jacobian's sparsity pattern from the model's program, and a Jacobian with one tangent per colour.

The adaptive step takes the exact Jacobian of the right-hand side by forward-mode
differentiation: ``jax.jacfwd`` pushes one tangent per state (and one for time) through the
model, 12 for dc_pump on the standstill mechanics. Most of the entries are structurally zero (a
servovalve spool does not see the tire's wind-up), and columns that share no row can share one
tangent (Curtis, Powell and Reid, 1974): seed the tangent with ones in all of them, and each
row's result belongs to the one column of the group that reaches it. dc_pump: 12 tangents ->
8; valve_hydrostatic 12 -> 6; electric 6 -> 5.

``jacobian_pattern`` reads the pattern off the jaxpr of the function, not off sampled values: it
propagates, equation by equation, which inputs each value's derivative can depend on. Where a
rule is not known exactly (loops, conditionals, linear solves, custom derivatives, any primitive
not listed) every output depends on every input of the equation, so the pattern can only be too
full (slower), never miss an entry. Values that carry no derivative (integers, booleans: indices,
comparisons, the predicates of ``select``) depend on nothing, as in ``jax.jvp``, which is what
makes the smooth switching's ``where``s sparse. Because a shared tangent only adds the
contributions of columns that reach other rows, the compressed Jacobian is the full one, entry
for entry (tests/test_sparsity.py checks it bitwise against ``jax.jacfwd``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.extend import core as jex_core

# primitives whose output element depends on the same elements of their (broadcast) operands
_ELEMENTWISE = frozenset(
    """abs acos acosh add asin asinh atan atan2 atanh cbrt clamp conj copy copy_p cos cosh digamma div
    erf erf_inv erfc exp exp2 expm1 imag integer_pow lgamma log log1p logistic max min mul neg nextafter
    pow real reduce_precision rem rsqrt select_n sin sinh sqrt square sub tan tanh convert_element_type
    add_any""".split()
)
# float outputs whose derivative is zero wherever it exists
_ZERO_DERIVATIVE = frozenset("floor ceil round sign stop_gradient".split())
_SUBJAXPR = ("jaxpr", "call_jaxpr")  # params holding the body of a call-like primitive


def _carries_derivative(aval) -> bool:
    return hasattr(aval, "dtype") and jnp.issubdtype(aval.dtype, jnp.inexact)


def _zeros(aval, n):
    return np.zeros(tuple(getattr(aval, "shape", ())) + (n,), dtype=bool)


def _everything(invals, outvars, n):
    """Conservative: every element of every output depends on everything any input depends on."""
    dep = np.zeros(n, dtype=bool)
    for d in invals:
        dep |= d.reshape(-1, n).any(axis=0)
    return [np.broadcast_to(dep, tuple(v.aval.shape) + (n,)).copy() for v in outvars]


def _propagate(jaxpr, invals, n):
    """Dependency sets (bool arrays: the value's shape + (n,)) of ``jaxpr``'s outputs."""
    env: dict = {}

    def read(v):
        if isinstance(v, jex_core.Literal):
            return _zeros(v.aval, n)
        return env[v]

    for v, d in zip(jaxpr.invars, invals, strict=True):
        env[v] = d
    for v in jaxpr.constvars:
        env[v] = _zeros(v.aval, n)
    for eqn in jaxpr.eqns:
        ins = [read(v) for v in eqn.invars]
        outs = _rule(eqn, ins, n)
        for v, d in zip(eqn.outvars, outs, strict=True):
            env[v] = d if _carries_derivative(v.aval) else _zeros(v.aval, n)
    return [read(v) for v in jaxpr.outvars]


def _rule(eqn, ins, n):
    name = eqn.primitive.name
    params = eqn.params
    outvars = eqn.outvars
    shape_of = lambda v: tuple(v.aval.shape)  # noqa: E731
    if name in _ZERO_DERIVATIVE:
        return [_zeros(v.aval, n) for v in outvars]
    if name in _ELEMENTWISE:
        shp = shape_of(outvars[0])
        cases = ins[1:] if name == "select_n" else ins  # the predicate carries no derivative
        dep = np.zeros(shp + (n,), dtype=bool)
        for d in cases:
            if d.shape[:-1] == shp or d.ndim == 1:
                dep |= np.broadcast_to(d, shp + (n,))
            else:
                return _everything(ins, outvars, n)
        return [dep]
    if name == "broadcast_in_dim":
        (d,) = ins[:1]
        shp, dims = tuple(params["shape"]), tuple(params["broadcast_dimensions"])
        expanded = [1] * len(shp)
        for src, dst in enumerate(dims):
            expanded[dst] = d.shape[src]
        return [np.broadcast_to(d.reshape(tuple(expanded) + (n,)), shp + (n,)).copy()]
    if name in ("reshape", "squeeze", "expand_dims"):
        d = ins[0]
        if name == "reshape" and params.get("dimensions") is not None:  # its transpose first
            d = np.transpose(d, tuple(params["dimensions"]) + (d.ndim - 1,))
        return [d.reshape(shape_of(outvars[0]) + (n,))]
    if name == "transpose":
        perm = tuple(params["permutation"])
        return [np.transpose(ins[0], perm + (len(perm),))]
    if name == "rev":
        d = ins[0]
        for ax in params["dimensions"]:
            d = np.flip(d, axis=ax)
        return [d.copy()]
    if name == "slice":
        strides = params["strides"] or (1,) * len(params["start_indices"])
        idx = tuple(
            slice(a, b, s) for a, b, s in zip(params["start_indices"], params["limit_indices"], strides, strict=True)
        )
        return [ins[0][idx].copy()]
    if name == "split":
        axis, out, start = params["axis"], [], 0
        for size in params["sizes"]:
            idx = (slice(None),) * axis + (slice(start, start + int(size)),)
            out.append(ins[0][idx].copy())
            start += int(size)
        return out
    if name == "dynamic_slice" and all(isinstance(v, jex_core.Literal) for v in eqn.invars[1:]):
        # constant start indices (clamped into the operand, as XLA does): a slice
        shp, sizes = ins[0].shape[:-1], params["slice_sizes"]
        starts = [min(max(int(v.val), 0), dim - size) for v, dim, size in zip(eqn.invars[1:], shp, sizes, strict=True)]
        return [ins[0][tuple(slice(a, a + s) for a, s in zip(starts, sizes, strict=True))].copy()]
    if name == "concatenate":
        return [np.concatenate(ins, axis=params["dimension"])]
    if name == "stack":
        return [np.stack(ins, axis=params["axis"])]
    if name == "pad":
        d, pv = ins
        cfg = params["padding_config"]
        if all(lo >= 0 and hi >= 0 and interior == 0 for lo, hi, interior in cfg):
            padded = np.pad(d, [(lo, hi) for lo, hi, _ in cfg] + [(0, 0)])
            pad_mask = np.pad(np.zeros(d.shape[:-1], dtype=bool), [(lo, hi) for lo, hi, _ in cfg], constant_values=True)
            padded[pad_mask] |= pv.reshape(n)
            return [padded]
        return _everything(ins, outvars, n)
    if name in ("reduce_sum", "reduce_max", "reduce_min", "reduce_prod"):
        return [ins[0].any(axis=tuple(params["axes"]))]
    if name in ("gather", "dynamic_slice"):
        # the indices carry no derivative: every output element may come from any operand element
        return _everything(ins[:1], outvars, n)
    if name in ("jit", "pjit", "closed_call", "core_call", "remat", "checkpoint"):
        for key in _SUBJAXPR:
            sub = params.get(key)
            if sub is not None:
                body = getattr(sub, "jaxpr", sub)  # a ClosedJaxpr's constants carry no derivative
                if len(body.invars) == len(ins):
                    return _propagate(body, ins, n)
        return _everything(ins, outvars, n)
    return _everything(ins, outvars, n)


def jacobian_pattern(fun: Callable[..., jax.Array], x: jax.Array, *args: Any) -> np.ndarray:
    """The structural sparsity of d fun(x, *args) / d x: a (len(fun(...)), len(x)) bool array.

    ``fun`` maps a vector ``x`` (and ``args``, held fixed) to a vector; only the shapes and
    dtypes of the arguments matter (they may be tracers of an enclosing trace).
    """
    spec = lambda a: jax.ShapeDtypeStruct(jnp.shape(a), jnp.result_type(a))  # noqa: E731
    closed = jax.make_jaxpr(fun)(spec(x), *jax.tree_util.tree_map(spec, args))
    n = int(np.prod(jnp.shape(x)))
    invals = [np.eye(n, dtype=bool).reshape(tuple(jnp.shape(x)) + (n,))]
    invals += [_zeros(v.aval, n) for v in closed.jaxpr.invars[1:]]
    (out,) = _propagate(closed.jaxpr, invals, n)
    return out.reshape(-1, n)


def _greedy(pattern, order):
    colour = np.full(pattern.shape[1], -1, dtype=int)
    taken: list[np.ndarray] = []  # the rows of each colour
    for j in order:
        for c, rows in enumerate(taken):
            if not np.any(rows & pattern[:, j]):
                colour[j] = c
                taken[c] = rows | pattern[:, j]
                break
        else:
            colour[j] = len(taken)
            taken.append(pattern[:, j].copy())
    return colour


def _dsatur(pattern):
    """Brelaz's DSATUR on the column intersection graph: next the column with the most distinct
    colours among its neighbours (ties: the most neighbours), the smallest colour it can take."""
    m = pattern.shape[1]
    adj = (pattern.T.astype(int) @ pattern.astype(int)) > 0
    np.fill_diagonal(adj, False)
    colour = np.full(m, -1, dtype=int)
    for _ in range(m):
        free = np.flatnonzero(colour < 0)
        sat = [len({colour[k] for k in np.flatnonzero(adj[j]) if colour[k] >= 0}) for j in free]
        deg = [int(adj[j].sum()) for j in free]
        j = free[max(range(free.size), key=lambda i: (sat[i], deg[i], -free[i]))]
        used = {colour[k] for k in np.flatnonzero(adj[j]) if colour[k] >= 0}
        colour[j] = next(c for c in range(m) if c not in used)
    return colour


def _exact(pattern, best, budget=200_000):
    """The fewest colours by backtracking (columns in decreasing degree), from the largest row's
    count of entries (a lower bound: its columns all differ) up to one below ``best``'s; None if
    none is found within ``budget`` assignments."""
    m = pattern.shape[1]
    adj = (pattern.T.astype(int) @ pattern.astype(int)) > 0
    np.fill_diagonal(adj, False)
    order = sorted(range(m), key=lambda j: (-int(adj[j].sum()), j))
    lower = int(pattern.sum(axis=1).max()) if pattern.size else 1
    steps = [0]

    def assign(k, colour, i):
        if i == m:
            return True
        j = order[i]
        used = {colour[q] for q in np.flatnonzero(adj[j]) if colour[q] >= 0}
        for c in range(min(k, 1 + max(colour.max(), -1) + 1)):  # a new colour only as the next one
            steps[0] += 1
            if c in used or steps[0] > budget:
                continue
            colour[j] = c
            if assign(k, colour, i + 1):
                return True
            colour[j] = -1
        return False

    for k in range(max(lower, 1), int(best.max()) + 1):
        colour = np.full(m, -1, dtype=int)
        if assign(k, colour, 0):
            return colour
        if steps[0] > budget:
            return None
    return None


def colouring(pattern: np.ndarray) -> np.ndarray:
    """A colour per column such that columns of one colour share no row (the tangents of
    ``jacfwd``): the fewest colours, by backtracking from the heuristics' best (greedy in column
    order, greedy by decreasing count of entries, DSATUR) where that is cheap (it is at the
    model's 5-16 columns). Returns the colour of each column."""
    pattern = np.asarray(pattern, dtype=bool)
    m = pattern.shape[1]
    if m == 0:
        return np.zeros(0, dtype=int)
    tries = [
        _greedy(pattern, range(m)),
        _greedy(pattern, sorted(range(m), key=lambda j: (-int(pattern[:, j].sum()), j))),
        _dsatur(pattern),
    ]
    best = min(tries, key=lambda c: int(c.max()))
    exact = _exact(pattern, best)
    return best if exact is None or exact.max() >= best.max() else exact


def jacfwd(
    fun: Callable[[jax.Array], tuple[jax.Array, Any]], pattern: np.ndarray
) -> Callable[[jax.Array], tuple[jax.Array, Any]]:
    """``jax.jacfwd(fun, has_aux=True)`` for ``fun(x) -> (vector, aux)`` with the Jacobian's
    ``pattern`` known: one tangent per colour of ``colouring(pattern)`` instead of one per column.
    Returns ``jac(x) -> (J, aux)``; the entries outside the pattern are zero."""
    pattern = np.asarray(pattern, dtype=bool)
    colour = colouring(pattern)
    k = int(colour.max()) + 1 if colour.size else 0
    seeds = np.zeros((k, pattern.shape[1]))
    seeds[colour, np.arange(pattern.shape[1])] = 1.0

    def jac(x):
        def push(v):
            return jax.jvp(fun, (x,), (v,), has_aux=True)

        _, compressed, aux = jax.vmap(push, out_axes=(None, -1, None))(jnp.asarray(seeds, x.dtype))
        # row i, column j: the tangent of j's colour, as a product with the 0/1 seed matrix: XLA's
        # CPU backend fused a gather of the columns with the tangents' computation, evaluating each
        # colour's tangent once per column of it (no faster than one tangent per column); a dot
        # is a kernel of its own (and an optimization barrier is dropped before fusion there)
        full = jnp.dot(compressed, jnp.asarray(seeds, x.dtype), precision=jax.lax.Precision.HIGHEST)
        return jnp.where(pattern, full, jnp.zeros((), full.dtype)), aux

    jac.colours = k  # type: ignore[attr-defined]  # the colour count, read by tests and the profile
    return jac
