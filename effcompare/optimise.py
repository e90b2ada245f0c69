"""Gradient-based optimisation through the simulation: what ``size --refine`` and ``tune`` share.

Both minimise a scalar of one or more runs over a few parameters with scipy's L-BFGS-B, the
derivatives by JAX through the fixed-step solver (``SolverOptions(method="fixed")``: ROS2 at a
fixed step inside ``lax.scan``, so that the result is a smooth function of the parameters,
where the adaptive step sequence makes it piecewise). Then the optimum is simulated again with
the solver the caller uses for its results.

* :func:`fixed_step` the fixed-step options of a solver setting,
* :func:`run_fixed` one case at parameter values given by path (traced),
* :func:`applicable_limits` and :func:`limit_penalty` the architecture's declared limits as a
  smooth penalty (``limits.violations``),
* :func:`value_and_grad` the objective and its gradient as one program, ``"forward"`` mode
  (``jax.jacfwd``: (1 + n) passes, no stored steps; cheap for a handful of parameters) or
  ``"reverse"`` (``jax.grad`` through the fixed step's ``lax.scan``: one pass back whatever the
  parameter count, the steps' intermediates stored),
* :func:`minimize` the L-BFGS-B loop on it.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    import jax

    from .architectures import Architecture
    from .cases import Case
    from .limits import Limit
    from .options import SolverOptions
    from .paramtree import ParamTree


def fixed_step(options: SolverOptions | Mapping[str, Any] | None, record: bool = False) -> SolverOptions:
    """The fixed-step (ROS2, step ``options.dt``) counterpart of ``options`` (a SolverOptions or a
    mapping of its fields)."""
    from .solver import SolverOptions

    base = options if isinstance(options, SolverOptions) else SolverOptions(**dict(options or {}))
    return dataclasses.replace(base, method="fixed", record=record)


def run_fixed(case: Case, opts: SolverOptions, values: Mapping[str, Any]) -> tuple[dict, Any]:
    """(result, parameter tree) of ``case`` through the fixed-step solver with ``values`` (SI,
    traced or not) replacing its parameters by path; pure, to be traced."""
    from .solver import CycleArrays, simulate

    n_out, per, _ = opts.grid(case.cycle.duration)
    p = case.paramset.tree().replace_paths(dict(values))
    return simulate(case.arch, case.mechanics, opts, n_out, per, p, CycleArrays.from_cycle(case.cycle)), p


def applicable_limits(arch: Architecture, row: Mapping) -> list[Limit]:
    """The architecture's limits whose metric ``row`` (a summary row) has a finite value."""
    return [
        lim
        for lim in arch.all_limits
        if isinstance(row.get(lim.metric), (int, float)) and math.isfinite(row[lim.metric])
    ]


def limit_penalty(limits: Sequence[Limit], out: Mapping, p: ParamTree, case: Case) -> jax.Array:
    """sum(max(0, g_i)^2) over the normalised violations g_i of ``limits`` on one traced run."""
    import jax.numpy as jnp

    from .limits import extrema_metrics, violations

    metrics = extrema_metrics(out["extrema"], hydraulic=bool(case.arch.hydraulic), xp=jnp)
    total: Any = 0.0
    for g in violations(limits, metrics, p, case.paramset):
        total = total + jnp.maximum(g, 0.0) ** 2
    return total


@dataclasses.dataclass
class Minimum:
    """What :func:`minimize` found: ``x`` (the normalised variables), ``fun`` (the objective
    there), ``start`` (the objective at ``x0``), iterations, evaluations (each a value and its
    gradient), scipy's message and the history [(x, value, aux)]."""

    x: np.ndarray
    fun: float
    start: float
    iterations: int
    evaluations: int
    message: str
    history: list


def value_and_grad(objective: Callable, mode: str = "forward", has_aux: bool = False) -> Callable:
    """``objective(x, *args)`` (a jax scalar, or (scalar, aux) with ``has_aux``) and its gradient in
    ``x`` as one jitted program returning (value, gradient) or ((value, aux), gradient).

    ``mode``: ``"forward"`` (``jax.jacfwd``) or ``"reverse"`` (``jax.value_and_grad``)."""
    import jax

    from .solver import jit

    if mode == "reverse":
        return jit(jax.value_and_grad(objective, has_aux=has_aux))
    if mode != "forward":
        raise ValueError(f"mode must be 'forward' or 'reverse', not {mode!r}")

    def forward(x, *a):
        def f(y):
            out = objective(y, *a)
            return (out[0], out) if has_aux else (out, out)

        jac, value = jax.jacfwd(f, has_aux=True)(x)
        return value, jac

    return jit(forward)


def minimize(
    both: Callable,
    x0: np.ndarray,
    bounds: Sequence[tuple[float, float]],
    *,
    maxiter: int,
    args: tuple = (),
    has_aux: bool = False,
    progress: Callable[[int, float], None] | None = None,
) -> Minimum:
    """Minimise with L-BFGS-B from ``x0`` inside ``bounds``; ``both(x, *args)`` is a
    :func:`value_and_grad` program (with ``has_aux``: its aux goes into the history);
    ``progress(evaluation, value)`` is called after each evaluation.

    A point where the run is not finite counts as 1e30 with a zero gradient, so that the line
    search backs off from it.
    """
    import jax.numpy as jnp
    from scipy.optimize import minimize as scipy_minimize

    history: list = []

    def fun(xn):
        v, g = both(jnp.asarray(xn), *args)
        aux = None
        if has_aux:
            v, aux = v
        v, g = float(v), np.asarray(g, dtype=float)
        history.append((np.asarray(xn, dtype=float).tolist(), v, aux))
        if progress is not None:
            progress(len(history), v)
        if not (math.isfinite(v) and np.all(np.isfinite(g))):
            return 1e30, np.zeros_like(g)
        return v, g

    x0 = np.asarray(x0, dtype=float)
    start = fun(x0)[0]
    res = scipy_minimize(fun, x0, jac=True, method="L-BFGS-B", bounds=list(bounds), options={"maxiter": int(maxiter)})
    return Minimum(
        x=np.asarray(res.x, dtype=float),
        fun=float(res.fun),
        start=float(start),
        iterations=int(res.nit),
        evaluations=len(history),
        message=str(res.message),
        history=history,
    )
