"""Power flows of dc_pump at one instant: exact closure and no negative loss, at random states."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from effcompare.mechanics import Inputs


def _states(n, seed=0):
    rng = np.random.default_rng(seed)
    bar = 1e5
    return [
        dict(
            x=np.array([
                rng.uniform(-0.5, 260) * bar, rng.uniform(-0.5, 260) * bar, rng.uniform(5, 30) * bar,
                rng.uniform(-1, 1), rng.uniform(-50, 50), rng.uniform(-1, 1),
                rng.uniform(0, 2.5e-3), rng.uniform(0, 2.5e-3), rng.uniform(-250, 250) * bar,
            ]),
            phi=rng.uniform(-0.6, 0.6), phid=rng.uniform(-0.8, 0.8),
            inp=Inputs(jnp.asarray(0.0), jnp.asarray(rng.uniform(-0.5, 0.5)), jnp.asarray(rng.uniform(-0.5, 0.5)),
                       jnp.asarray(0.0), jnp.asarray(0.0), jnp.asarray(rng.uniform(80, 280)), jnp.asarray(0.0),
                       jnp.asarray(0.6)),
        )
        for _ in range(n)
    ]


@pytest.mark.parametrize("arrangement", ["single", "cross_connected_pair"])
@pytest.mark.parametrize("geometry", ["constant_arm", "mounting_points"])
def test_power_closes_exactly_and_losses_nonnegative(dc_pump, arrangement, geometry):
    from effcompare.architectures.registry import build

    _, ps = dc_pump
    ps = ps.with_overrides({"cylinder.arrangement": arrangement, "joint.geometry": geometry})
    arch = build(ps)
    p = ps.tree()

    @jax.jit
    def check(x, phi, phid, inp):
        ev = arch.evaluate(x, phi, phid, inp, p)
        def stored(xx, ph):
            return arch.evaluate(xx, ph, phid, inp, p).stored_energy

        _, ds = jax.jvp(stored, (x, phi), (ev.dx, phid))
        losses = sum(ev.losses.values())
        scale = jnp.abs(ev.shaft_power) + jnp.abs(ev.actuator_power) + losses + jnp.abs(ds)
        return ev.shaft_power - ev.actuator_power - losses - ds, scale, jnp.stack(list(ev.losses.values()))

    for s in _states(40, seed=hash((arrangement, geometry)) % 1000):
        resid, scale, losses = check(jnp.asarray(s["x"]), jnp.asarray(s["phi"]), jnp.asarray(s["phid"]), s["inp"])
        # an identity of the model: only float64 rounding of terms up to ~1e5 W remains
        assert abs(float(resid)) <= 1e-9 * float(scale) + 1e-9
        assert np.all(np.asarray(losses) >= -1e-9 * float(scale))


def test_zero_displacement_flow_and_sign(dc_pump):
    """beta > 0 fills side A; the volumetric loss flows from high to low port."""
    arch, ps = dc_pump
    p = ps.tree()
    omega = 157.08
    q, dp_port, torque, lv, lt = arch.pump(jnp.asarray(0.5), omega, jnp.asarray(100e5), 1e8, p)
    assert float(q) > 0 and float(q) < 0.5 * float(p.pump.displacement) * omega
    q0, _, _, _, _ = arch.pump(jnp.asarray(0.0), omega, jnp.asarray(100e5), 1e8, p)
    assert float(q0) < 0  # leakage from A (high) back to B at zero stroke
    # motoring quadrant: load drives the pump (beta > 0, B above A): torque below the ideal, may turn negative
    _, _, tm, _, _ = arch.pump(jnp.asarray(1.0), omega, jnp.asarray(-150e5), 1e8, p)
    assert float(tm) < 0  # energy returned to the shaft
