"""RODAS3's and RODAS4's coefficients, checked on problems with known solutions
(simulate.rodas3_step, simulate.rodas4_step).

Prothero-Robinson: y' = lam (y - phi(t)) + phi'(t), y(0) = phi(0), solution y = phi(t) for every
lam. Time is carried as the last state (dt/dt = 1), as in ``simulate``. Non-stiff (lam = -1):
the global error falls as h^3 and the error estimate (the local error of the embedded
second-order solution) as h^3 (RODAS4: h^4 and h^4, embedded third order). Stiff (lam = -1e6,
h lam up to -1e5): L-stability and stiff accuracy keep the error at the level of the smooth
solution's, where a method without them would carry the stiff mode's error along.
"""

import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
import pytest

from effcompare.simulate import rodas3_step, rodas4_step


def _problem(lam):
    def g(z):
        y, t = z[0], z[1]
        f = jnp.stack([lam * (y - jnp.sin(t)) + jnp.cos(t), jnp.ones(())])
        return f, (f, None)

    return g


def _factorize(jac, gh):
    lu = jsl.lu_factor(jnp.eye(jac.shape[0]) - gh * jac)
    return lambda r: (jsl.lu_solve(lu, r), jnp.asarray(True))


def _integrate(lam, h, t_end=1.0, method=rodas3_step):
    g = _problem(lam)
    step = jax.jit(lambda z: method(g, _factorize, z, h))
    z = jnp.asarray([0.0, 0.0])
    est = []
    for _ in range(int(round(t_end / h))):
        z, err, _, ok, _, _ = step(z)
        assert bool(ok)
        est.append(abs(float(err[0])))
    return float(z[0]) - np.sin(float(z[1])), max(est)


def test_rodas3_is_third_order_with_a_second_order_embedded_solution():
    errs, ests = zip(*[_integrate(-1.0, h) for h in (0.1, 0.05, 0.025)])
    global_orders = np.log2(np.abs(errs[:-1]) / np.abs(errs[1:]))
    local_orders = np.log2(np.asarray(ests[:-1]) / np.asarray(ests[1:]))
    assert np.all(np.abs(global_orders - 3.0) < 0.25), global_orders
    assert np.all(np.abs(local_orders - 3.0) < 0.25), local_orders  # local error of an order-2 method


@pytest.mark.parametrize("h", [0.1, 0.01])
def test_rodas3_damps_stiff_modes(h):
    err, _ = _integrate(-1e6, h)
    assert abs(err) < 1e-6, err


def test_rodas4_is_fourth_order_with_a_third_order_embedded_solution():
    errs, ests = zip(*[_integrate(-1.0, h, method=rodas4_step) for h in (0.2, 0.1, 0.05)])
    global_orders = np.log2(np.abs(errs[:-1]) / np.abs(errs[1:]))
    local_orders = np.log2(np.asarray(ests[:-1]) / np.asarray(ests[1:]))
    assert np.all(np.abs(global_orders - 4.0) < 0.25), global_orders
    assert np.all(np.abs(local_orders - 4.0) < 0.25), local_orders  # local error of an order-3 method


@pytest.mark.parametrize("h", [0.1, 0.01])
def test_rodas4_damps_stiff_modes(h):
    err, _ = _integrate(-1e6, h, method=rodas4_step)
    assert abs(err) < 1e-7, err
