"""RODAS3's and RODAS4's coefficients, checked on problems with known solutions
(solver.rodas3_step, solver.rodas4_step).

Prothero-Robinson: y' = lam (y - phi(t)) + phi'(t), y(0) = phi(0), solution y = phi(t) for every
lam. Time is carried as the last state (dt/dt = 1), as in ``simulate``. Non-stiff (lam = -1):
the global error falls as h^3 and the error estimate (the local error of the embedded
second-order solution) as h^3 (RODAS4: h^4 and h^4, embedded third order). Stiff (lam = -1e6,
h lam up to -1e5): L-stability and stiff accuracy keep the error at the level of the smooth
solution's, where a method without them would carry the stiff mode's error along.
"""

import functools

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import pytest

from effcompare.solver import rodas3_step, rodas4_step


def _problem(lam):
    def g(z):
        y, t = z[0], z[1]
        f = jnp.stack([lam * (y - jnp.sin(t)) + jnp.cos(t), jnp.ones(())])
        return f, (f, None)

    return g


def _factorize(jac, gh):
    lu = jsl.lu_factor(jnp.eye(jac.shape[0]) - gh * jac)
    return lambda r: (jsl.lu_solve(lu, r), jnp.asarray(True))


@functools.cache
def _stepper(method):
    """The jitted step ``(z, h, lam) -> method's outputs`` (one compile per method: the step and
    the problem's stiffness are arguments)."""
    return jax.jit(lambda z, h, lam: method(_problem(lam), _factorize, z, h))


def _integrate(lam, h, t_end=1.0, method=rodas3_step):
    step = _stepper(method)
    z = jnp.asarray([0.0, 0.0])
    est = []
    for _ in range(int(round(t_end / h))):
        z, err, _, ok, _, _ = step(z, np.float64(h), np.float64(lam))
        assert bool(ok)
        est.append(abs(float(err[0])))
    return float(z[0]) - np.sin(float(z[1])), max(est)


# (step, step sizes, order p (embedded order p - 1), stiff-decay bound)
METHODS = {"rodas3": (rodas3_step, (0.1, 0.05, 0.025), 3, 1e-6),
           "rodas4": (rodas4_step, (0.2, 0.1, 0.05), 4, 1e-7)}


@pytest.mark.parametrize("name", sorted(METHODS))
def test_order_and_embedded_order(name):
    """Global error falls as h^p; the error estimate, the local error of the order-(p - 1)
    embedded solution, as h^p too."""
    method, hs, order, _ = METHODS[name]
    errs, ests = zip(*[_integrate(-1.0, h, method=method) for h in hs], strict=True)
    global_orders = np.log2(np.abs(errs[:-1]) / np.abs(errs[1:]))
    local_orders = np.log2(np.asarray(ests[:-1]) / np.asarray(ests[1:]))
    assert np.all(np.abs(global_orders - order) < 0.25), global_orders
    assert np.all(np.abs(local_orders - order) < 0.25), local_orders


@pytest.mark.parametrize("name", sorted(METHODS))
@pytest.mark.parametrize("h", [0.1, 0.01])
def test_damps_stiff_modes(name, h):
    method, _, _, bound = METHODS[name]
    err, _ = _integrate(-1e6, h, method=method)
    assert abs(err) < bound, err
