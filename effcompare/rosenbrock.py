"""The Rosenbrock schemes' coefficients and steps (the integrator: effcompare/integrator.py).

RODAS4 (Hairer and Wanner, Solving ODEs II, 2nd ed. 1996, sec. IV.7, in KPP's coefficients): six
stages, order 4, L-stable, stiffly accurate, its embedded third-order solution the error estimate.
RODAS3 (Sandu et al., Atmos. Environ. 31, 1997): order 3. ``GAMMA``: the ROS2 W-method's gamma
(Verwer, Spee, Blom and Hundsdorfer, SIAM J. Sci. Comput. 20, 1999), whose step the integrator
builds from the model's own right-hand side.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:
    from .arrays import Real

# g(z) -> (f(z), (f(z), aux)), and jac(z) -> (J, (f(z), aux)); aux: the model's signals at z, a
# pytree the step passes through
StepFunction = Callable[[jax.Array], tuple[jax.Array, Any]]
# factorize(J, gamma h) -> solve, solve(r) -> (u, ok) with (I - gamma h J) u = r
Factorize = Callable[[jax.Array, Any], Callable[[jax.Array], tuple[jax.Array, jax.Array]]]
# (z_new, error estimate, aux at z, all solves ok, f(z), f at the embedded solution)
StepResult = tuple[jax.Array, jax.Array, Any, jax.Array, jax.Array, jax.Array]

GAMMA = 1.0 + 1.0 / math.sqrt(2.0)
# RODAS4 (Hairer and Wanner, Solving ODEs II, 2nd ed. 1996, sec. IV.7) in the transformed form of
# KPP's Rosenbrock integrators: the strictly lower triangles of A and C, row by row
# (A[i][j] = _RODAS4_A[i (i - 1) / 2 + j], stages 0-based), gamma = 1/4. Stiffly accurate: the
# last stage point is the embedded third-order solution, M = A's last row + (.., 1, 1), E = (0, .., 1)
_RODAS4_A = (1.544, 0.9466785280815826, 0.2557011698983284, 3.314825187068521, 2.896124015972201,
             0.9986419139977817, 1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895,
             1.221224509226641, 6.019134481288629, 12.53708332932087, -0.687886036105895, 1.0)
_RODAS4_C = (-5.6688, -2.430093356833875, -0.2063599157091915, -0.1073529058151375, -9.594562251023355,
             -20.47028614809616, 7.496443313967647, -10.24680431464352, -33.99990352819905, 11.70890893206160,
             8.083246795921522, -7.981132988064893, -31.52159432874371, 16.31930543123136, -6.058818238834054)
RODAS4_A = np.array([[_RODAS4_A[i * (i - 1) // 2 + j] if j < i else 0.0 for j in range(6)] for i in range(6)])
RODAS4_C = np.array([[_RODAS4_C[i * (i - 1) // 2 + j] if j < i else 0.0 for j in range(6)] for i in range(6)])
RODAS4_GAMMA = 0.25


def rodas3_step(
    g: StepFunction, factorize: Factorize, z: jax.Array, h: Real, jac: StepFunction | None = None
) -> StepResult:
    """One RODAS3 step of z' = f(z) (module docstring), ``g(z) -> (f(z), (f(z), aux))``,
    ``factorize(J, gamma h) -> solve``, ``solve(r) -> (u, ok)`` with (I - gamma h J) u = r.

    Returns (z_new, error estimate K4, aux at z, all solves ok, f(z), f(z4)) with z4 the embedded
    second-order solution. Coefficients: KPP's Rodas3 (a21 = 0, a31 = 2, a32 = 0, a41 = 2, a42 = 0,
    a43 = 1; c21 = 4, c31 = 1, c32 = -1, c41 = 1, c42 = -1, c43 = -8/3; m = (2, 0, 1, 1),
    e = (0, 0, 0, 1), gamma = 1/2), checked by tests/test_integrator.py (orders 3 and 2, stiff decay).
    ``jac(z) -> (J, (f(z), aux))``: the Jacobian (default ``jax.jacfwd(g, has_aux=True)``).
    """
    jmat, (f0, aux0) = (jac or jax.jacfwd(g, has_aux=True))(z)
    gh = 0.5 * h  # gamma h, gamma = 1/2
    solve = factorize(jmat, gh)  # (1/(gamma h) - J) K = r  <=>  K = gamma h (I - gamma h J)^-1 r
    u1, ok1 = solve(f0)
    k1 = gh * u1
    u2, ok2 = solve(f0 + (4.0 / h) * k1)  # stage 2 reuses f(z)
    k2 = gh * u2
    f3, _ = g(z + 2.0 * k1)
    u3, ok3 = solve(f3 + (k1 - k2) / h)
    k3 = gh * u3
    z4 = z + 2.0 * k1 + k3  # the embedded second-order solution
    f4, _ = g(z4)
    u4, ok4 = solve(f4 + (k1 - k2 - (8.0 / 3.0) * k3) / h)
    k4 = gh * u4
    return z4 + k4, k4, aux0, ok1 & ok2 & ok3 & ok4, f0, f4


def rodas4_step(
    g: StepFunction, factorize: Factorize, z: jax.Array, h: Real, jac: StepFunction | None = None
) -> StepResult:
    """One RODAS4 step of z' = f(z) (module docstring), with ``g``, ``factorize`` and ``jac`` as for
    ``rodas3_step``. Stages 2-6 run in a ``lax.scan`` over the rows of A and C, so the program
    holds one copy of the model for them (unrolled, the six evaluations made valve_hydrostatic's
    compile 1.4x longer: 15.4 s against 10.9 s; the same steps and results).

    Returns (z_new, error estimate K6, aux at z, all solves ok, f(z), f(z6)) with z6, the last
    stage point, the embedded third-order solution. Checked by tests/test_integrator.py (orders 4
    and 3, stiff decay).
    """
    a_rows, c_rows = jnp.asarray(RODAS4_A, z.dtype), jnp.asarray(RODAS4_C, z.dtype)
    s = a_rows.shape[0]
    jmat, (f0, aux0) = (jac or jax.jacfwd(g, has_aux=True))(z)
    gh = RODAS4_GAMMA * h
    solve = factorize(jmat, gh)  # (1/(gamma h) - J) K = r  <=>  K = gamma h (I - gamma h J)^-1 r
    u1, ok1 = solve(f0)
    ks0 = jnp.zeros((s,) + z.shape, z.dtype).at[0].set(gh * u1)

    def stage(carry, row):
        ks, ok = carry
        a, c, i = row
        fi, _ = g(z + a @ ks)
        u, oki = solve(fi + (c / h) @ ks)
        return (ks.at[i].set(gh * u), ok & oki), fi

    (ks, ok), fs = jax.lax.scan(stage, (ks0, ok1), (a_rows[1:], c_rows[1:], jnp.arange(1, s)))
    z6 = z + a_rows[-1] @ ks
    return z6 + ks[-1], ks[-1], aux0, ok, f0, fs[-1]
