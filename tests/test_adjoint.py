"""The replay adjoint (effcompare/adjoint.py) on the study tests' 3 s ramp with dc_pump.

The record is taken with a capacity below the run's step count, so that the rerun with a larger
one is what every test reads; the reverse pass is checked against forward mode along the same
recorded steps (the same derivative of the same discrete run: equal to rounding), and the
replay's fuel against the recorded run's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

# traced dc_pump parameters that move its fuel on the ramp: the pump's loss map, the charge
# pump, the standstill tire friction (the load the steering works against) and a hose
PATHS = ("pump.loss_scale", "charge_pump.hm_efficiency", "tires.friction_standstill", "friction.coulomb")
SMALL_CAPACITY = 64  # below the ramp's accepted steps: the record must be taken again, not cut short


@pytest.fixture(scope="module")
def case(ramp_slow):
    import jax.numpy as jnp

    from effcompare import adjoint
    from effcompare.architectures.registry import as_architecture
    from effcompare.cycles import as_cycle
    from effcompare.mechanics import MODELS
    from effcompare.params import ParamTree
    from effcompare.solver import SolverOptions
    from effcompare.workday import _cycle_arrays

    arch, ps = as_architecture("dc_pump")
    cycle = as_cycle(str(ramp_slow))
    cyc = _cycle_arrays([cycle])[cycle.name]
    mech = MODELS[cycle.mechanics]
    opts = SolverOptions(record=False)
    p = ParamTree({k: jnp.asarray(v, dtype=jnp.float64) for k, v in ps.tree().flat().items()})
    rec = adjoint.record_steps(arch, mech, opts, p, cyc, capacity=SMALL_CAPACITY)
    return {"arch": arch, "ps": ps, "cycle": cycle, "cyc": cyc, "mech": mech, "opts": opts, "p": p, "rec": rec}


@pytest.mark.slow
def test_the_record_is_taken_again_when_it_overflows(case):
    rec, cycle = case["rec"], case["cycle"]
    assert rec["ok"]
    assert rec["steps"] > SMALL_CAPACITY, "the ramp no longer overflows the small capacity: nothing rerun"
    h, t = rec["h"], rec["t"]
    assert h.shape == t.shape == (rec["steps"],)
    assert np.all(h > 0) and np.all(np.diff(t) > 0)
    # every accepted step, none lost: the steps cover the cycle, each ends where the next begins
    assert t[-1] == pytest.approx(float(cycle.duration), rel=1e-12)
    assert np.allclose(np.diff(np.r_[0.0, t]), h, rtol=1e-9, atol=1e-12)


@pytest.mark.slow
def test_reverse_mode_equals_forward_mode_along_the_recorded_steps(case):
    import jax.numpy as jnp

    from effcompare import adjoint
    from effcompare.params import ParamTree

    c = case
    value, grad = adjoint.fuel_gradient(c["arch"], c["mech"], c["opts"], c["p"], c["cyc"], c["rec"])
    # the replay (padded with no-op steps of h = 0 to a power of two) is the recorded run
    assert len(c["rec"]["h"]) < adjoint.replay_length(c["rec"]["steps"])
    assert value == pytest.approx(c["rec"]["fuel"], rel=1e-12)
    flat = c["p"].flat()
    tangents = {k: np.zeros(len(PATHS)) for k in flat}
    for j, path in enumerate(PATHS):
        tangents[path][j] = float(c["ps"].value(path))  # d ln(param) = 1
    dp = ParamTree({k: jnp.asarray(v) for k, v in tangents.items()})
    forward = adjoint.fuel_tangents(c["arch"], c["mech"], c["opts"], c["p"], dp, c["cyc"], c["rec"])
    for j, path in enumerate(PATHS):
        reverse = float(grad[path]) * float(c["ps"].value(path))
        print(f"{path}: reverse {reverse:.15e} forward {float(forward[j]):.15e} kg")
        assert math.isfinite(reverse) and reverse != 0.0, path
        assert reverse == pytest.approx(float(forward[j]), rel=1e-8), path
