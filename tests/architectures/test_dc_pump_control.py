"""dc_pump's controllers: the pressure cut-off, the flow gain's independence of engine speed, the
hand-set choice, and the damping of the oil-column mode (a linearisation at a state mid-ramp)."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from effcompare.mechanics import Inputs

BAR = 1e5


def _inputs(cmd=0.0, rate=0.0, engine_rpm=1500.0):
    return Inputs(jnp.asarray(0.0), jnp.asarray(cmd), jnp.asarray(rate), jnp.asarray(0.0), jnp.asarray(0.0),
                  jnp.asarray(engine_rpm * np.pi / 30), jnp.asarray(0.0), jnp.asarray(0.6))


def _command(arch, p, inp, p1, p2, dp1=0.0, dp2=0.0, phi=0.0):
    from effcompare.components.cylinder import cylinder_areas
    from effcompare.mechanics import actuator_kinematics

    a1, a2 = cylinder_areas(p, arch.arrangement)
    _, dsdphi = actuator_kinematics(jnp.asarray(phi), arch.geometry, p)
    omega = p.pump.speed_ratio * inp.engine_speed
    beta, _, _ = arch.controller(jnp.asarray(phi), jnp.asarray(0.0), dsdphi, a1, a2, omega, jnp.asarray(p1),
                                 jnp.asarray(p2), jnp.asarray(dp1), jnp.asarray(dp2), jnp.asarray(p1 - p2), inp, p)
    return float(beta), float(p.pump.displacement * omega)


def test_cutoff_takes_displacement_back_near_the_limit(dc_pump):
    arch, ps = dc_pump
    p = ps.tree()
    lim = float(p.control.pressure_limit)
    # an error of -10 deg asks for nearly full displacement into side A (articulation to the right)
    inp = _inputs(cmd=np.radians(-10.0))
    free, _ = _command(arch, p, inp, 50 * BAR, 25 * BAR)
    assert free > 0.9
    # well below the limit the cut-off leaves the request alone
    low, _ = _command(arch, p, inp, lim - 100 * BAR, 25 * BAR)
    assert abs(low - free) < 1e-6
    # at the limit nothing fills A; above it the pump draws from A
    at, _ = _command(arch, p, inp, lim, 25 * BAR)
    above, _ = _command(arch, p, inp, lim + 10 * BAR, 25 * BAR)
    assert abs(at) < 0.03 and above < 0
    # a fast pressure rise is taken back before the pressure arrives (the cut-off's lead)
    rising, _ = _command(arch, p, inp, lim - 10 * BAR, 25 * BAR, dp1=5000 * BAR)
    assert rising < 0.05
    # the side that is not filled is not limited: drawing from a high side A is always allowed
    back, _ = _command(arch, p, _inputs(cmd=np.radians(10.0)), lim + 10 * BAR, 25 * BAR)
    assert back < -0.9


def test_flow_gain_does_not_change_with_engine_speed(dc_pump):
    """A flat table gives the same pump flow per degree of error at 800 and 2600 rpm; the hand-set
    displacement gain gives 3.25 times the flow at 2600 rpm."""
    arch, ps = dc_pump
    flat = ps.with_overrides({f"control.table.flow_gain_{i}": "6 L/min/deg" for i in (1, 2, 3)})
    from effcompare.architectures.registry import build

    arch = build(flat)
    p = flat.tree()
    err = np.radians(0.05)
    flows = []
    for rpm in (800.0, 2600.0):
        beta, q_full = _command(arch, p, _inputs(cmd=err, engine_rpm=rpm), 25 * BAR, 25 * BAR)
        flows.append(-beta * q_full * 6e4)  # [L/min], into side B
    assert flows[0] == pytest.approx(6.0 * 0.05, rel=1e-3) and flows[1] == pytest.approx(flows[0], rel=1e-3)
    fixed = ps.with_overrides({"control.schedule": "fixed"})
    arch_f = build(fixed)
    pf = fixed.tree()
    q = [(-_command(arch_f, pf, _inputs(cmd=err, engine_rpm=r), 25 * BAR, 25 * BAR)[0]
          * _command(arch_f, pf, _inputs(cmd=err, engine_rpm=r), 25 * BAR, 25 * BAR)[1]) for r in (800.0, 2600.0)]
    assert q[1] / q[0] == pytest.approx(2600 / 800, rel=1e-3)
    # the hand-set choice is the section-5 law: -max_swash tanh(gain err) at zero command rate
    beta_f, _ = _command(arch_f, pf, _inputs(cmd=err), 25 * BAR, 25 * BAR)
    assert beta_f == pytest.approx(-float(pf.control.max_swash) * np.tanh(float(pf.control.gain) * err), rel=1e-9)


@functools.cache
def _system_jacobian(arch, mech):
    """Jitted ``(y, t, p, cycle arrays) -> d(dy/dt)/dy`` of the simulation's right-hand side (one
    compile per architecture and mechanics, the state and parameters as arguments)."""
    from effcompare import solver

    return jax.jit(lambda y, t, p, ca: jax.jacfwd(lambda yy: solver._system(arch, mech, p, ca)(yy, t)[0])(y))


def _mode(arch, ps, cycle, t_end):
    """Oil-column mode (w_n, zeta) of the frozen-time linearisation at t_end of ``cycle``."""
    from effcompare import solver
    from effcompare.architectures.registry import build
    from effcompare.mechanics import MODELS

    keep = cycle.time <= t_end + 1e-9
    short = dataclasses.replace(cycle, **{f.name: getattr(cycle, f.name)[keep] for f in dataclasses.fields(cycle)
                                          if isinstance(getattr(cycle, f.name), np.ndarray)
                                          and getattr(cycle, f.name).shape == cycle.time.shape})
    mech = MODELS[cycle.mechanics]
    # at the cycle's engine speed (the governed engine's speed state is not part of the circuit's mode)
    ps = ps.with_overrides({"engine.governor": "prescribed"})
    arch = build(ps)
    p = ps.tree()
    out = solver.run(arch, mech, p, short)
    y = jnp.asarray(out["final_state"])
    jac = np.asarray(_system_jacobian(arch, mech)(y, jnp.asarray(float(short.time[-1])), p,
                                                  solver.CycleArrays.for_program(short)))
    scale = np.asarray(tuple(arch.state_scale) + tuple(mech.state_scale))
    ev = np.linalg.eigvals(jac * scale[None, :] / scale[:, None])
    osc = ev[(ev.imag > 1.0) & (np.abs(ev) < 200.0)]
    k = int(np.argmin(-osc.real / np.abs(osc)))  # the least damped oscillatory mode
    return float(np.abs(osc[k])), float(-osc[k].real / np.abs(osc[k])), out


def test_pressure_feedback_damps_the_oil_column_mode(dc_pump):
    """Mid-way up the first 20 deg/s ramp (the frame scrubbing on concrete): the hand-set
    controller leaves the oil-column mode at a damping ratio below 0.1; the tuned one more than
    doubles it (0.13 at the defaults; docs/controllers.md: 0.31 at 0.1 L/min/bar, where the lane
    change overshoots 5.3 %)."""
    from effcompare.architectures.registry import build
    from effcompare.cycles import resolve_cycle

    _, ps = dc_pump
    cycle = resolve_cycle("standstill_ramps_20dps")
    wn_f, zeta_f, _ = _mode(build(ps.with_overrides({"control.schedule": "fixed"})),
                            ps.with_overrides({"control.schedule": "fixed"}), cycle, 2.0)
    wn_t, zeta_t, out = _mode(build(ps), ps, cycle, 2.0)
    print(f"fixed: w_n {wn_f:.1f} rad/s zeta {zeta_f:.3f}; tuned: w_n {wn_t:.1f} rad/s zeta {zeta_t:.3f}")
    assert 10.0 < wn_f < 30.0 and zeta_f < 0.1
    assert zeta_t > 0.1 and zeta_t > 2.0 * zeta_f


@pytest.mark.parametrize("name", ["dc_pump", "valve_hydrostatic", "electric"])
def test_tunable_paths_are_numeric_parameters_of_the_file(name):
    from effcompare.architectures.registry import resolve_architecture

    arch, ps = resolve_architecture(name)
    assert arch.tunable, name
    for path in (*arch.tunable, *(arch.hand_set_gains or ())):
        assert path in ps.params, (name, path)
