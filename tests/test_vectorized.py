"""The same compiled function runs a batch of design variants: vmap equals the loop; grad is finite."""

import dataclasses

import jax
import numpy as np
import pytest

from effcompare import solver
from effcompare.cycles import resolve_cycle
from effcompare.mechanics import MODELS
from effcompare.params import broadcast_batch
from effcompare.solver import CycleArrays, SolverOptions, run, simulate


def _scale(integrals, key):
    """The magnitude an integral is compared at: its own, except the governed engine's stall term,
    which is 0 above the stall speed (its value here is rounding, ~1e-15 J): at the brake work's,
    the balance it enters."""
    if key == "engine_stall" and "engine_brake" in integrals:
        return float(np.max(np.abs(integrals["engine_brake"])))
    return float(np.max(np.abs(integrals[key])))


def _short_static(t_end=2.0):
    """First 2 s of static_loading (the ramp up), to keep CI fast."""
    c = resolve_cycle("static_loading")
    keep = c.time < t_end
    def cut(a):
        return np.append(a[keep], np.interp(t_end, c.time, a))

    return dataclasses.replace(
        c, time=np.append(c.time[keep], t_end), articulation_cmd=cut(c.articulation_cmd), speed=cut(c.speed),
        engine_speed=cut(c.engine_speed), base_torque=cut(c.base_torque), tire_friction=cut(c.tire_friction),
    )


def test_vmap_equals_loop(dc_pump):
    arch, ps = dc_pump
    cyc = _short_static()
    mech = MODELS[cyc.mechanics]
    # landing on every output sample, as a recorded run does: the batch takes the same steps as
    # each variant alone (the landings re-align any rounding difference)
    opts = SolverOptions(record=False, land_on_samples=True)
    disp = np.array([14.0, 18.0, 22.0]) * 1e-6 / (2 * np.pi)
    charge = np.array([5.0, 6.0, 8.0]) * 1e-6 / (2 * np.pi)
    batch, n = broadcast_batch(ps.tree(), {"pump.displacement": disp, "charge_pump.displacement": charge})
    assert n == 3
    out_b = run(arch, mech, batch, cyc, opts, batched=True)
    singles = []
    for i in range(n):
        single = ps.with_overrides({"pump.displacement": disp[i], "charge_pump.displacement": charge[i]}, where="si")
        singles.append(single)
        out_s = run(arch, mech, single.tree(), cyc, opts)
        for k, v in out_s["integrals"].items():
            # same operations, batched: equal to rounding
            np.testing.assert_allclose(out_b["integrals"][k][i], v, rtol=1e-9, atol=1e-9, err_msg=k)
    # and the variants differ (a bigger pump follows the ramp better): the batch is not one run repeated
    assert len({round(float(x), 3) for x in out_b["integrals"]["shaft"]}) == 3

    # without time series the batch runs one while loop over the whole cycle (each variant at its
    # own pace); with them, one loop per output sample (the variants wait for each other at every
    # sample): the same steps, the same energies
    out_r = run(arch, mech, batch, cyc, SolverOptions(record=True), batched=True)
    for k in ("steps", "rejected", "lu_rejections"):
        np.testing.assert_array_equal(out_r["solver"][k], out_b["solver"][k], err_msg=k)
    for k, v in out_r["integrals"].items():
        np.testing.assert_allclose(out_b["integrals"][k], v, rtol=1e-12, atol=1e-12 * _scale(out_r["integrals"], k),
                                   err_msg=k)

    # a sweep's default: steps on the cycle rows only, at most max_step long: fewer steps, the same
    # energies within the error control (0.1 % of the shaft energy; fuel 0.2 %; the integral of the
    # squared tracking error, a difference of two close angles squared, 0.5 %: measured 0.05-0.2 %,
    # and both within 0.25 % of a solve at rtol 1e-6), and no step longer than max_step
    sweep = SolverOptions(record=False)
    assert not sweep.land_on_samples
    misses = solver._program.cache_info().misses
    out_n = run(arch, mech, batch, cyc, sweep, batched=True)
    # the landing is an argument of the program (options.TRACED): the landing batch's program ran it
    assert solver._program.cache_info().misses == misses
    assert np.all(out_n["solver"]["steps"] < out_r["solver"]["steps"])
    assert np.all(out_n["solver"]["max_step"] <= sweep.max_step * (1 + 1e-12))
    shaft = out_r["integrals"]["shaft"]
    for k, v in out_r["integrals"].items():
        if k.startswith("fuel") or k == "tracking_sq":
            np.testing.assert_allclose(out_n["integrals"][k], v, rtol=2e-3 if k.startswith("fuel") else 5e-3, err_msg=k)
        else:
            np.testing.assert_array_less(np.abs(out_n["integrals"][k] - v), 1e-3 * np.abs(shaft), err_msg=k)
    # ... and each variant alone within the error control of its batched run (not to rounding:
    # without the landings a flipped accept decision is not re-aligned)
    for i, single in enumerate(singles):
        out_s = run(arch, mech, single.tree(), cyc, sweep)
        np.testing.assert_allclose(out_s["integrals"]["shaft"], out_n["integrals"]["shaft"][i], rtol=1e-3)

    # a variant that fails (here a NaN displacement) is marked, and the others keep their results
    bad, _ = broadcast_batch(ps.tree(), {"pump.displacement": np.array([disp[0], np.nan, disp[2]]),
                                         "charge_pump.displacement": charge})
    out_f = run(arch, mech, bad, cyc, opts, batched=True)  # landing: the others bitwise as before
    assert list(map(bool, out_f["finite"])) == [True, False, True]
    out_fn = run(arch, mech, bad, cyc, sweep, batched=True)  # and a sweep's default
    assert list(map(bool, out_fn["finite"])) == [True, False, True]
    for i in (0, 2):
        for k, v in out_b["integrals"].items():
            np.testing.assert_allclose(out_f["integrals"][k][i], v[i], rtol=1e-12, atol=1e-9, err_msg=k)
            np.testing.assert_allclose(out_fn["integrals"][k][i], out_n["integrals"][k][i], rtol=1e-12, atol=1e-9,
                                       err_msg=k)


def test_max_step_caps_the_adaptive_step(dc_pump):
    """The 20 ms default cap cannot bind on the ramp's ~20 ms rows, so a tighter cap is checked:
    no accepted step above it, and at least duration / cap steps."""
    arch, ps = dc_pump
    cyc = _short_static()
    opts = SolverOptions(record=False, max_step=4e-3)
    out = run(arch, MODELS[cyc.mechanics], ps.tree(), cyc, opts)
    assert float(out["solver"]["max_step"]) <= 4e-3 * (1 + 1e-12)
    assert int(out["solver"]["steps"]) >= cyc.duration / 4e-3
    assert bool(out["finite"])
    with pytest.raises(ValueError, match="max_step"):
        SolverOptions(max_step=0.0)


def test_grad_of_shaft_energy_wrt_displacement_is_finite(dc_pump):
    """Reverse mode through the fixed-step solver (the one ``size --refine`` differentiates: its
    result is a smooth function of the parameters; the adaptive one's step sequence is not, and
    reverse mode does not pass a while loop)."""
    arch, ps = dc_pump
    cyc = _short_static(0.8)
    mech = MODELS[cyc.mechanics]
    opts = SolverOptions(method="fixed", record=False)
    n_out, per, _ = opts.grid(cyc.duration)
    cyc_arrays = CycleArrays.from_cycle(cyc)
    p0 = ps.tree()

    def shaft_energy(disp, p, c):
        return simulate(arch, mech, opts, n_out, per, p.replace_paths({"pump.displacement": disp}), c)["integrals"][
            "shaft"]

    # one program for the gradient and the central difference's two values (value_and_grad's value
    # is the forward run), compiled with the simulation programs' options (solver.jit)
    value_and_grad = solver.jit(jax.value_and_grad(shaft_energy))
    d0 = float(ps.value("pump.displacement"))  # a Python float at every call: one argument type
    _, g = value_and_grad(d0, p0, cyc_arrays)
    assert np.isfinite(float(g))
    # sign and size against a central difference (the integrand is smooth: rounded kinks)
    h = 1e-3 * d0
    up, down = (float(value_and_grad(d0 + s * h, p0, cyc_arrays)[0]) for s in (1.0, -1.0))
    fd = (up - down) / (2 * h)
    assert float(g) == pytest.approx(fd, rel=2e-2)


@pytest.mark.skipif(
    len(jax.devices()) < 2, reason="one device: nothing to split over (effcompare asks for one per core)"
)
def test_a_batch_split_over_devices_equals_the_batch_on_one(dc_pump):
    """solver.run splits a batch over the devices (jax.shard_map, each share in its own loop),
    padding an odd batch: the variants come back in order, with the results of one device's run
    (landing on the samples, as in test_vmap_equals_loop, so that rounding cannot move a step)."""
    from effcompare import solver as sim

    arch, ps = dc_pump
    cyc = _short_static(1.0)
    mech = MODELS[cyc.mechanics]
    # three variants: an odd batch, padded to four over two devices (the program and shape of
    # test_vmap_equals_loop's batch of three); the one-device call on them is the whole-batch call
    # of the chunking test below (one program for both)
    disp = np.array([14.0, 20.0, 26.0]) * 1e-6 / (2 * np.pi)
    batch, n = broadcast_batch(ps.tree(), {"pump.displacement": disp})
    opts = SolverOptions(record=False, land_on_samples=True)
    assert sim.batch_devices(n) == min(len(jax.devices()), n) and sim.batch_devices(1) == 1
    split = run(arch, mech, batch, cyc, opts, batched=True)
    n_out, per, _ = opts.grid(cyc.duration)
    one = sim.call_batched(sim._compiled(arch, mech, opts.for_batch(n), n_out, per, True), batch,
                           CycleArrays.from_cycle(cyc), threads=1)
    assert split["integrals"]["shaft"].shape == (n,)
    for k in ("steps", "rejected"):
        np.testing.assert_array_equal(split["solver"][k], one["solver"][k], err_msg=k)
    for k, v in one["integrals"].items():
        np.testing.assert_allclose(split["integrals"][k], v, rtol=1e-9, atol=1e-9 * _scale(one["integrals"], k),
                                   err_msg=k)
    assert np.all(np.diff(split["integrals"]["shaft"]) != 0.0)  # three different variants, not one repeated


def test_a_large_batch_runs_in_equal_chunks_with_the_results_of_one_call(dc_pump, monkeypatch):
    """solver.call_batched runs a batch above MAX_LANES_PER_DEVICE variants per device in
    sequential calls of one program (chunk_batch: equal chunks, the last padded): the variants
    come back in order with the results of one call (landing on the samples, as above)."""
    from effcompare import solver as sim

    arch, ps = dc_pump
    cyc = _short_static(1.0)
    mech = MODELS[cyc.mechanics]
    # three variants in chunks of two: two chunks, the last padded (the whole batch in one call is
    # the one-device program of test_a_batch_split_over_devices_equals_the_batch_on_one)
    disp = np.array([14.0, 20.0, 26.0]) * 1e-6 / (2 * np.pi)
    batch, n = broadcast_batch(ps.tree(), {"pump.displacement": disp})
    opts = SolverOptions(record=False, land_on_samples=True)
    n_out, per, _ = opts.grid(cyc.duration)
    whole = sim.call_batched(sim._compiled(arch, mech, opts.for_batch(n), n_out, per, True), batch,
                             CycleArrays.from_cycle(cyc), threads=1)
    monkeypatch.setattr(sim, "MAX_LANES_PER_DEVICE", 2)
    chunks, m = sim.chunk_batch(batch, 1)
    assert m == n and len(chunks) == 2 and {int(np.shape(c["pump.displacement"])[0]) for c in chunks} == {2}
    assert sim.lanes_per_device(n, 1) == 2 and sim.lanes_per_device(4, 2) == 2
    seven, _ = broadcast_batch(ps.tree(), {"pump.displacement": np.linspace(14.0, 26.0, 7) * 1e-6 / (2 * np.pi)})
    chunks7, m7 = sim.chunk_batch(seven, 1)  # seven variants: four chunks of two (not run: the split alone)
    assert m7 == 7 and len(chunks7) == 4 and {int(np.shape(c["pump.displacement"])[0]) for c in chunks7} == {2}
    last = np.asarray(seven["pump.displacement"])[[6, 6]]  # the last chunk: the last variant and its repeat
    np.testing.assert_array_equal(np.asarray(chunks7[-1]["pump.displacement"]), last)
    chunked = sim.call_batched(sim._compiled(arch, mech, opts.for_batch(2), n_out, per, True), batch,
                               CycleArrays.from_cycle(cyc), threads=1)
    for k in ("steps", "rejected"):
        np.testing.assert_array_equal(chunked["solver"][k], whole["solver"][k], err_msg=k)
    for k, v in whole["integrals"].items():
        assert chunked["integrals"][k].shape == (n,)
        np.testing.assert_allclose(chunked["integrals"][k], v, rtol=1e-9, atol=1e-9 * _scale(whole["integrals"], k),
                                   err_msg=k)
