"""Loader mechanics on their own: kinematics, stick without creep, slide at the scrub limit."""

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from effcompare.mechanics import Inputs, Standstill, Travelling
from effcompare.mechanics.base import axle_loads


def _inputs(speed=0.0, mu=0.65):
    z = jnp.asarray(0.0)
    return Inputs(z, z, z, jnp.asarray(speed), z, jnp.asarray(157.0), z, jnp.asarray(mu))


@functools.cache
def _compiled(mech, torque_fn):
    """Jitted right-hand side and its Jacobian in x, ``(t, x, inputs, p, torque args)``: one
    compile each per mechanics model and torque law, whatever its arguments."""

    def rhs(t, x, inp, p, targs):
        return mech.derivatives(x, torque_fn(t, x, *targs), inp, p)[0]

    return jax.jit(rhs), jax.jit(jax.jacfwd(rhs, argnums=1))


def _integrate(mech, p, torque_fn, x0, inp, t_end, targs=()):
    """Radau solve of the mechanics alone; torque_fn(t, x, *targs) [N m]. Time goes in as a
    float64 scalar whichever type scipy passes (a Python float or a numpy float64 would each
    compile a program of its own)."""
    f, jac = _compiled(mech, torque_fn)
    targs = tuple(np.float64(a) for a in targs)
    sol = solve_ivp(lambda t, x: np.asarray(f(np.float64(t), jnp.asarray(x), inp, p, targs)), (0, t_end),
                    np.asarray(x0), method="Radau",
                    jac=lambda t, x: np.asarray(jac(np.float64(t), jnp.asarray(x), inp, p, targs)),
                    rtol=1e-9, atol=1e-11, dense_output=True)
    assert sol.success
    return sol


def _hold(t, x, phi0):  # a stiff PD holds the articulation
    return 2e6 * (phi0 - x[0]) - 2e5 * x[1]


def _ramp(t, x, torque):  # to ``torque`` in 2 s, then held
    return torque * jnp.minimum(t / 2.0, 1.0)


def _constant(t, x, torque):
    return torque


@pytest.mark.parametrize("phi_deg", [5.0, 20.0, 35.0])
def test_stiff_tires_give_kinematic_yaw_rate(dc_pump, phi_deg):
    """Very stiff tires, low speed, phi held: r -> u sin(phi) / (b cos(phi) + c) for a = d = 0."""
    _, ps = dc_pump
    ps = ps.with_overrides({"tires.cornering_front": "2000", "tires.cornering_rear": "2000",
                            "tires.friction_travel": "50", "vehicle.a": "0", "vehicle.d": "0"})
    p = ps.tree()
    mech = Travelling()
    phi0 = math.radians(phi_deg)
    u = 1.0
    sol = _integrate(mech, p, _hold, [phi0, 0, 0, 0], _inputs(speed=u, mu=50.0), 20.0, (phi0,))
    r = sol.y[3, -1]
    b, c = 1.06, 1.06
    expected = u * math.sin(phi0) / (b * math.cos(phi0) + c)
    # tire slip of a 2000 /rad tire under the turn's lateral load leaves an error ~ 1e-4 relative;
    # a small-angle model would be off by 1 - sin(phi)/phi, 6 % at 35 deg
    assert r == pytest.approx(expected, rel=2e-3)
    assert abs(sol.y[2, -1]) < 1e-3  # front axle (a = 0) has no lateral velocity


def test_standstill_holds_below_scrub_limit_without_creep(dc_pump):
    _, ps = dc_pump
    p = ps.tree()
    mech = Standstill()
    n_front, _ = axle_loads(p)
    t_max = float(n_front) * 0.65 * 2.12 / 2
    # the operator leans on the frame: torque ramps to 45 % of the scrub limit in 2 s, then holds
    # (inside the elastic range of the tire patch, half the wind-up: above it the patch pre-slides)
    sol = _integrate(mech, p, _ramp, [0.0, 0.0, 0.0], _inputs(mu=0.65), 12.0, (0.45 * t_max,))
    t = np.linspace(6.0, 12.0, 2001)
    phi, z = sol.sol(t)[0], sol.sol(t)[2]
    z_max = float(p.tires.windup_angle)
    # no creep: the frame angle equals the elastic wind-up, no plastic slip accumulated (a
    # regularised sign() would creep at eps * atanh(0.45) rad/s for ever); it still rings
    # (damping ratio about 0.03), so compare the mean over the last 6 s with T/T_max * z_max
    assert np.max(np.abs(phi - z)) < 1e-9
    assert np.mean(phi) == pytest.approx(0.45 * z_max, rel=1e-2)


def test_standstill_slides_above_scrub_limit(dc_pump):
    _, ps = dc_pump
    p = ps.tree()
    mech = Standstill()
    n_front, _ = axle_loads(p)
    t_max = float(n_front) * 0.65 * 2.12 / 2
    torque = 1.3 * t_max
    # time constant I_J / damping is about 1.8 s: 30 s reaches the terminal speed
    sol = _integrate(mech, p, _constant, [0.0, 0.0, 0.0], _inputs(mu=0.65), 30.0, (torque,))
    damping = 350 + float(p.tires.lateral_damping)
    # terminal sliding speed: (T - T_max) / damping
    assert sol.y[1, -1] == pytest.approx((torque - t_max) / damping, rel=2e-3)
