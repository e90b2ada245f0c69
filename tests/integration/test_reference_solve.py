"""effcompare's default RODAS4 run (adaptive step) against an independent tight-tolerance scipy solve.

The reference (tests/reference.py) integrates the same right-hand side with Radau at
rtol = 1e-8, the energy integrals as quadrature states under the same error control, restarting
at every cycle row. The requirement checked here is the issue's "within 0.5 % in every energy
category" with the default solver (SolverOptions(): adaptive RODAS4, rtol = atol = 1e-3; the ROS2
option too, on static_loading):

* every loss category whose reference magnitude is more than 1 % of the shaft energy: within
  0.5 % of itself; the smaller ones (a fraction of a percent of the shaft energy, where 0.5 % of
  the category is below what any balance resolves): within 0.5 % of the shaft energy, absolute;
* shaft energy and actuator work: within 0.5 % of themselves;
* articulation angle within 0.1 deg at every decimated sample time of the run;
* a sweep's settings (``SolverOptions(record=False)``: no time series, steps landing on no sample
  and crossing the cycle rows under error control, at most 50 ms): the same energy requirement
  (the angle has no samples to compare).

Whole cycles, not truncated windows: measured here (2 cores shared with other work), the Radau
rtol = 1e-8 reference takes 22-32 s on static_loading (10.6 s, 288 pieces) and 30-39 s on
lane_change_20kmh (8 s, 154 pieces), well under the 60 s that would call for a window;
effcompare's run 14-17 s each (mostly compilation); the rtol = 1e-9 solve of the convergence
check about 25-35 s; about 2-2.5 min for the module. ``truncate_cycle`` (tests/reference.py) cuts a
window, to pass to both solvers, if this gets slower.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from effcompare.architectures.registry import resolve_architecture
from effcompare.cycles import resolve_cycle
from effcompare.energy import CATEGORIES
from effcompare.mechanics import MODELS
from effcompare.solver import SolverOptions, run
from tests.reference import reference_solve, truncate_cycle

REL = 0.005  # 0.5 %: categories, shaft, actuator
SMALL_SHARE = 0.01  # categories below 1 % of the shaft energy are checked against 0.5 % of it
ANGLE_DEG = 0.1
CONVERGED_REL = 1e-5  # reference rtol 1e-8 vs 1e-9


def _solve(cycle_name, t_end=None, rtols=(1e-8,), also=None):
    """effcompare's default run and the reference solve(s) of the identical problem (``also``:
    SolverOptions of a second effcompare run of it, ``out_also``)."""
    arch, ps = resolve_architecture("dc_pump")
    p = ps.tree()
    cycle = resolve_cycle(cycle_name)
    if t_end is not None:
        cycle = truncate_cycle(cycle, t_end)
    mech = MODELS[cycle.mechanics]
    t0 = time.perf_counter()
    out = run(arch, mech, p, cycle, SolverOptions())
    run_wall = time.perf_counter() - t0
    samples = np.asarray(out["series"]["time_s"])
    refs = {rtol: reference_solve(arch, mech, p, cycle, rtol=rtol, sample_times=samples) for rtol in rtols}
    case = {"cycle": cycle, "out": out, "run_wall_s": run_wall, "refs": refs, "ref": refs[rtols[0]]}
    t0 = time.perf_counter()
    case["out_sweep"] = run(arch, mech, p, cycle, SolverOptions(record=False))
    case["run_wall_sweep_s"] = time.perf_counter() - t0
    if also is not None:  # the same sample times (every adaptive run lands on each output sample)
        t0 = time.perf_counter()
        case["out_also"] = run(arch, mech, p, cycle, also)
        case["run_wall_also_s"] = time.perf_counter() - t0
        np.testing.assert_array_equal(np.asarray(case["out_also"]["series"]["time_s"]), samples)
    return case


def test_truncate_cycle_is_the_same_cycle():
    """The window both solvers get is the original cycle on [0, t_end] (cheap, not slow)."""
    cycle = resolve_cycle("static_loading")
    for t_end in (5.5, float(cycle.time[40] - cycle.time[0])):  # between rows, and on a row
        cut = truncate_cycle(cycle, t_end)
        assert cut.duration == pytest.approx(t_end, abs=1e-12)
        assert np.all(np.diff(cut.time) > 0)
        t = np.linspace(cut.time[0], cut.time[-1], 2001)
        for col in ("articulation_cmd", "speed", "engine_speed", "base_torque"):
            np.testing.assert_allclose(
                np.interp(t, cut.time, getattr(cut, col)), np.interp(t, cycle.time, getattr(cycle, col)), atol=1e-12
            )


@pytest.fixture(scope="module")
def static_loading():
    # ROS2 at rtol = atol = 3e-4: at the default 1e-3 its first-order error estimate lets 1.2 % through
    # in the pump's volumetric loss (2,046 J against 2,023; 6 % of the shaft energy) with the rows
    # crossed (1,981 attempts; landing on the rows 2,034 J, 0.55 %; with the table's slope as
    # command rate the rows keep its steps short, 4,232 attempts). 3e-4: 2,027 J (+0.21 %), 3,307
    # attempts; RODAS4 at 1e-3 2,022.65
    return _solve("static_loading", also=SolverOptions(scheme="ros2", rtol=3e-4, atol=3e-4))


@pytest.fixture(scope="module")
def lane_change():
    # rtol 1e-9 too: the convergence check (test_reference_is_converged) reuses this solve
    return _solve("lane_change_20kmh", rtols=(1e-8, 1e-9))


def _table(case) -> tuple[str, list[str]]:
    """Every integral side by side, and the violations of the requirement."""
    out, ref = case["out"], case["ref"]
    shaft_ref = ref["integrals"]["shaft"]
    st = ref["stats"]
    lines = [
        f"{case['cycle'].name}: run {case['run_wall_s']:.1f} s (dt = {float(out['step']):g} s); reference "
        f"{st['method']} rtol {st['rtol']:g} {st['wall_s']:.1f} s "
        f"({st['pieces']} pieces, {st['nfev']} f, {st['njev']} J, {st['nlu']} LU)",
        f"{'integral':24s} {'effcompare':>14s} {'reference':>14s} {'rel':>10s} {'/shaft':>10s}  rule",
    ]
    bad = []
    for key in ("shaft", "actuator", *(f"loss_{c}" for c in CATEGORIES)):
        a, b = float(out["integrals"][key]), ref["integrals"][key]
        diff = a - b
        rel = diff / abs(b) if b != 0 else (0.0 if diff == 0 else math.inf)
        of_shaft = diff / abs(shaft_ref)
        if key in ("shaft", "actuator") or abs(b) > SMALL_SHARE * abs(shaft_ref):
            rule, ok = "rel 0.5 %", abs(diff) <= REL * abs(b)
        else:
            rule, ok = "abs 0.5 % of shaft", abs(diff) <= REL * abs(shaft_ref)
        lines.append(f"{key:24s} {a:14.6g} {b:14.6g} {rel:10.2e} {of_shaft:10.2e}  {rule}{'' if ok else '  FAIL'}")
        if not ok:
            bad.append(
                f"{key}: {a:.6g} J vs reference {b:.6g} J ({rel:+.3%} of itself, {of_shaft:+.3%} of shaft; {rule})"
            )
    st_run = float(out["stored_end"] - out["stored_start"])
    st_ref = ref["stored_end"] - ref["stored_start"]
    of_shaft = (st_run - st_ref) / abs(shaft_ref)
    lines.append(f"{'stored change (info)':24s} {st_run:14.6g} {st_ref:14.6g} {'':10s} {of_shaft:10.2e}")
    return "\n".join(lines), bad


def _articulation(case):
    t = np.asarray(case["out"]["series"]["time_s"])
    diff = np.asarray(case["out"]["series"]["articulation_deg"]) - case["ref"]["articulation_deg"]
    assert np.all(np.isfinite(diff))
    k = int(np.argmax(np.abs(diff)))
    over = np.abs(diff) > ANGLE_DEG
    first = float(t[np.argmax(over)]) if over.any() else None
    return float(abs(diff[k])), float(t[k]), int(over.sum()), first, t.size


def _check(case, angle=True):
    table, bad = _table(case)
    if not angle:
        print(table)
        assert not bad, "effcompare run vs reference:\n  " + "\n  ".join(bad) + "\n" + table
        return
    worst, at, n_over, first, n = _articulation(case)
    table += (
        f"\narticulation: max |diff| {worst:.4g} deg at t = {at:.2f} s; {n_over} of {n} samples over {ANGLE_DEG} deg"
        + (f" (first at t = {first:.2f} s)" if first is not None else "")
    )
    print(table)
    if worst > ANGLE_DEG:
        bad.append(f"articulation differs by {worst:.4g} deg at t = {at:.2f} s (limit {ANGLE_DEG} deg)")
    assert not bad, "effcompare run vs reference:\n  " + "\n  ".join(bad) + "\n" + table


@pytest.mark.slow
def test_static_loading_matches_reference(static_loading):
    _check(static_loading)


@pytest.mark.slow
def test_ros2_option_matches_reference(static_loading):
    _check({**static_loading, "out": static_loading["out_also"], "run_wall_s": static_loading["run_wall_also_s"]})


@pytest.mark.slow
@pytest.mark.parametrize("which", ["static_loading", "lane_change"])
def test_sweep_settings_match_reference(which, request):
    case = request.getfixturevalue(which)
    _check({**case, "out": case["out_sweep"], "run_wall_s": case["run_wall_sweep_s"]}, angle=False)


@pytest.mark.slow
def test_lane_change_matches_reference(lane_change):
    # The lane change's load reversal during the ramp to +9 deg (t = 1.34-1.37 s), where the check
    # valves switch sides, is the sensitive point: the reference (and Radau down to rtol 1e-3, on
    # the first 2.5 s) lets check valve A close and side A take the load, with the valves then
    # alternating until about 2 s. ROS2 at a fixed step of 2.5e-4 s or more keeps A open and loads
    # side B (another branch; the run's own energy balance still closes to 6e-6 of the shaft
    # energy): at 5e-4 s shaft -0.69 %, pump_torque -0.94 %, throttling -4.8 %, friction -3.5 %,
    # actuator -7.9 % (a small net: -27 J), angle 0.62 deg off (first over 0.1 deg at t = 1.42 s),
    # and the lift of valve B goes to -0.64 mm, a non-physical undershoot. dt = 2e-4, 1.6e-4,
    # 1.25e-4, 6.25e-5 s and the adaptive default agree with the reference (at the fixed steps:
    # shaft within 4e-6, every category within 5e-4 of itself, angle within 0.0015 deg).
    _check(lane_change)


@pytest.mark.slow
def test_reference_is_converged(lane_change):
    """rtol 1e-8 vs 1e-9 (lane change: the case with check-valve switching at the load reversal)."""
    a, b = lane_change["refs"][1e-8], lane_change["refs"][1e-9]
    shaft = b["integrals"]["shaft"]
    for ref in (a, b):
        st = ref["stats"]
        print(f"rtol {st['rtol']:g}: shaft {ref['integrals']['shaft']:.10g} J, {st['wall_s']:.1f} s, {st['nfev']} f")
    assert abs(a["integrals"]["shaft"] - shaft) <= CONVERGED_REL * abs(shaft)
    for key, v in b["integrals"].items():
        if key.startswith("loss_") or key == "actuator":
            assert abs(a["integrals"][key] - v) <= CONVERGED_REL * abs(shaft), key
    assert np.max(np.abs(a["articulation_deg"] - b["articulation_deg"])) < 1e-4
    # and the reference closes its own energy balance (the powers close at every instant)
    for ref in (a, b):
        integ = ref["integrals"]
        residual = (
            integ["shaft"]
            - integ["actuator"]
            - sum(integ[f"loss_{c}"] for c in CATEGORIES)
            - (ref["stored_end"] - ref["stored_start"])
        )
        assert abs(residual) <= 1e-7 * abs(integ["shaft"])
