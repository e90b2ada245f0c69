"""Sizing sweeps: feasibility against a hand calculation, rows reproducible alone, Dask = in-process,
resume, refinement no worse than the grid."""

import json
import math

import numpy as np
import pandas as pd
import pytest

from effcompare import cases as study
from effcompare.cli import main
from effcompare.solver import SolverOptions

RATE = 25.0  # deg/s, commanded articulation rate to the right (the pump fills side A)


@pytest.fixture(scope="module")
def ramp_cycle(tmp_path_factory):
    import importlib.util
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "make_paper_cycles", Path(__file__).resolve().parent.parent / "scripts" / "make_paper_cycles.py"
    )
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    # one long ramp to -40 deg at 25 deg/s, corners rounded at 40 deg/s^2 as the built-in cycles
    t, a = gen.profile([(0, 0.3), (-40, 0.8)], rate=RATE, accel=40.0)
    f = tmp_path_factory.mktemp("cyc") / "ramp_right.csv"
    rows = "\n".join(f"{ti:.6f},{ai:.6f},0,1500,0" for ti, ai in zip(t, a, strict=True))
    f.write_text(
        "# name: ramp_right\n# source: test: one long ramp to the right at 25 deg/s\n# mechanics: one_dof\n"
        "time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm,engine_base_torque_Nm\n" + rows + "\n"
    )
    return f


def _size(tmp_path, name, cycle, *grid, extra=()):
    out = tmp_path / name
    argv = ["size", "-a", "dc_pump", "-c", str(cycle), "--chunk", "4", "-o", str(out)]
    for g in grid:
        argv += ["--grid", g]
    assert main(argv + list(extra)) == 0
    return out, pd.read_csv(out / "sweep.csv")


@pytest.fixture(scope="module")
def hand_sweep(tmp_path_factory, ramp_cycle, dc_pump):
    """Pump displacement just below and just above the hand-calculated need."""
    _, ps = dc_pump
    bore = ps.value("cylinder.bore")
    area_a = math.pi / 4 * bore**2
    arm = ps.value("joint.arm")
    omega = 1500 * 2 * math.pi / 60
    flow = area_a * arm * math.radians(RATE)  # [m^3/s] the piston side must be filled with
    need = flow / omega * 2 * math.pi  # [m^3/rev] ideal displacement
    need_cc = need * 1e6
    tmp = tmp_path_factory.mktemp("hand")
    lo, hi = 0.88 * need_cc, 1.15 * need_cc  # leakage takes ~4 %: 0.88 x is short, 1.15 x enough
    grid = f"pump.displacement={lo!r}:{hi!r}:2"
    out, sweep = _size(tmp, "s", ramp_cycle, grid)
    return need_cc, out, sweep, grid


def test_pump_just_too_small_is_infeasible_just_large_enough_is_feasible(hand_sweep):
    need_cc, _, sweep, _ = hand_sweep
    assert 15 < need_cc < 25  # 47.8 cm^2 x 0.2 m x 25 deg/s = 25 L/min at 1500 rpm
    small, large = sweep.iloc[0], sweep.iloc[1]
    assert small["status"] == "infeasible" and "tracking" in small["reason"]
    assert large["status"] == "ok", large["reason"]
    assert small["pump.displacement"] == pytest.approx(0.88 * need_cc * 1e-6)  # sweep.csv: m^3/rev


def test_sweep_row_reproduces_alone(hand_sweep, ramp_cycle):
    _, _, sweep, _ = hand_sweep
    row = sweep.iloc[1]
    case = study.resolve_case(
        "dc_pump", str(ramp_cycle), {"pump.displacement": f"{float(row['pump.displacement']) * 1e6!r} cm^3/rev"}
    )
    alone, _, _ = study.simulate_case(case)  # as ``compare`` runs it: steps on every output sample
    same, _, _ = study.simulate_case(case, SolverOptions(record=False))  # with the sweep's solver settings
    for k in ("shaft_energy_J", "actuator_work_J", "loss_pump_torque_J", "loss_charge_J", "fuel_g", "tracking_max_deg"):
        # the same settings, one variant instead of a vmapped chunk: the same operations in another
        # program (measured 1e-7 apart; a rounding difference that flips one accept decision would
        # be ~1e-5, within the error control: no landing on the samples re-aligns it)
        assert same[k] == pytest.approx(row[k], rel=1e-4), k
        # a recorded run steps on every 10 ms output sample, a sweep on the cycle rows only (at most
        # 20 ms): two solutions within the error control (rtol 1e-3). Measured: energies and fuel
        # 1e-6 to 3e-5 apart, the largest tracking error 6.7e-4 deg (3.6e-4 of it)
        tol = dict(abs=5e-3) if k == "tracking_max_deg" else dict(rel=2e-4)
        assert alone[k] == pytest.approx(row[k], **tol), k


def test_resume_reuses_finished_chunks(hand_sweep, ramp_cycle, capsys):
    _, out, sweep, grid = hand_sweep
    chunks = sorted((out / "chunks").glob("*.json"))
    assert chunks
    stamp = [c.stat().st_mtime_ns for c in chunks]
    code = main(["size", "-a", "dc_pump", "-c", str(ramp_cycle), "--chunk", "4", "-o", str(out), "--grid", grid])
    assert code == 0
    assert "resuming" in capsys.readouterr().err
    assert [c.stat().st_mtime_ns for c in chunks] == stamp
    again = pd.read_csv(out / "sweep.csv")
    np.testing.assert_allclose(again.shaft_energy_J, sweep.shaft_energy_J, rtol=1e-12)


def test_dask_cluster_equals_in_process(tmp_path, ramp_cycle, hand_sweep):
    distributed = pytest.importorskip("dask.distributed")
    _, _, sweep, grid = hand_sweep
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        _, remote = _size(tmp_path, "dask", ramp_cycle, grid, extra=["--scheduler", cluster.scheduler_address])
    for k in ("shaft_energy_J", "fuel_g", "tracking_max_deg"):
        np.testing.assert_allclose(remote[k], sweep[k], rtol=1e-9)
    assert list(remote.status) == list(sweep.status)


def test_worker_processes_equal_in_process(tmp_path, ramp_cycle, hand_sweep):
    """--workers 2 with one variant per chunk: two spawned processes, the rows of the same chunks
    run in this process (--chunk 1) to rounding, and hand_sweep's at the error control's level.

    Why not hand_sweep's rows to 1e-9: they come from another program. There the two variants are
    one chunk (--chunk 4 is cut to the 2 variants) split over this process's devices (one per core,
    solver.batch_devices: on 2 cores a shard_map over 2 devices, one variant each), while each
    worker of --workers 2 gets cores / 2 devices (workers.spawn_pool) and runs its one-variant
    chunk on one device, unsplit, as this process does with --chunk 1. Since the governed engine
    (engine.governor) the two programs round differently, and on this cycle that flips one accept
    decision of the adaptive step (SolverOptions.land_on_samples: a batch's variant against the
    variant in another program). Measured on 2 cores, the larger pump: 130 accepted steps and
    11731.61158 J of shaft energy split over 2 devices, 129 steps and 11731.58694 J on one (2e-6);
    before the engine state the two were equal to the CSV's 10 digits, and with
    engine.governor=prescribed they still differ (135 and 133 steps). The program store is not the
    cause: off in tests (EFFCOMPARE_CACHE=0), and on (exported, then loaded) it gave the same
    numbers both ways. The same chunks here and in the workers are the same program on one device
    each: equal rows (measured to the CSV's 10 digits, store on or off)."""
    _, _, sweep, grid = hand_sweep
    _, here = _size(tmp_path, "here", ramp_cycle, grid, extra=["--chunk", "1"])
    _, local = _size(tmp_path, "workers", ramp_cycle, grid, extra=["--chunk", "1", "--workers", "2"])
    for k in ("shaft_energy_J", "fuel_g", "tracking_max_deg"):
        np.testing.assert_allclose(local[k], here[k], rtol=1e-9, err_msg=k)
        # another program (above): within the error control, as test_sweep_row_reproduces_alone
        np.testing.assert_allclose(local[k], sweep[k], rtol=1e-4, err_msg=k)
    assert list(local.status) == list(here.status) == list(sweep.status)


def test_bad_workers_exit_2(capsys, ramp_cycle):
    for value in ("0", "two", "-1"):
        assert main(["size", "-a", "dc_pump", "-c", str(ramp_cycle), "--grid", "pump.displacement=10:20:2",
                     "--workers", value]) == 2
        err = capsys.readouterr().err
        assert "--workers" in err and "Traceback" not in err


def test_bad_grid_exit_2(capsys, ramp_cycle):
    for grid, frag in (("pump.displacement=10:20", "START:STOP:NUM"), ("pump.displacement=10 bar:20:3", "does not fit"),
                       ("pump.nothing=1:2:2", "no such"), ("pump.displacement=-1:20:3", "greater than 0")):
        assert main(["size", "-a", "dc_pump", "-c", str(ramp_cycle), "--grid", grid]) == 2
        err = capsys.readouterr().err
        assert frag in err and "Traceback" not in err


def test_combined_cycles_row_takes_peaks_rates_and_counts_over_the_cycles():
    """sizing._combine on two synthetic rows: energies per working hour of the mix, the peaks and
    margins over both cycles, the machine's L/h as the share-weighted rate, solver counts summed."""
    from effcompare.cases import EXTRA_COLUMNS, SUMMARY_COLUMNS
    from effcompare.sizing import _combine

    def row(status, d, shaft, overload, margin, lph, steps, current):
        r = {k: 1.0 for k in SUMMARY_COLUMNS + EXTRA_COLUMNS}
        r.update(status=status, reason="" if status == "ok" else "x", duration_s=d, shaft_energy_J=shaft,
                 actuator_work_J=0.5 * shaft, engine_overload_Nm=overload, engine_torque_margin_Nm=margin,
                 machine_fuel_L_per_h=lph, solver_steps=steps, solver_rejected_steps=1, solver_lu_rejections=0,
                 solver_min_step_s=1e-3 * steps, peak_motor_current_A=current, balance_residual_rel=1e-4)
        return r

    a = row("ok", 10.0, 100.0, 0.0, 50.0, 8.0, 1000, float("nan"))
    b = row("infeasible", 20.0, 400.0, 5.0, -5.0, 12.0, 3000, float("nan"))
    (r,) = _combine({"A": [a], "B": [b]}, {"A": 0.25, "B": 0.75}, 1)
    assert r["status"] == "infeasible" and r["cycle"] == "A+B" and r["duration_s"] == 3600.0
    assert r["shaft_energy_J"] == pytest.approx(0.25 * 360 * 100.0 + 0.75 * 180 * 400.0)
    assert r["engine_overload_Nm"] == 5.0 and r["engine_torque_margin_Nm"] == -5.0
    assert r["machine_fuel_L_per_h"] == pytest.approx(0.25 * 8.0 + 0.75 * 12.0)
    assert r["solver_steps"] == 4000 and r["solver_rejected_steps"] == 2 and r["solver_min_step_s"] == 1.0
    assert math.isnan(r["peak_motor_current_A"])  # no cycle has one: stays NaN
    assert r["steering_efficiency"] == pytest.approx(0.5)


def test_resume_recomputes_what_an_edited_cycle_made_stale(tmp_path, capsys):
    """A copy of a built-in cycle, sized into one folder three times: unchanged, the rerun resumes
    (chunk untouched); with its articulation halved, the rerun says which file changed, recomputes
    and gives the edited cycle's numbers."""
    from effcompare.cycles import builtin_cycles

    lines = builtin_cycles()["static_loading"].read_text().splitlines()
    head = [ln for ln in lines if ln.startswith("#")] + [next(ln for ln in lines if ln.startswith("time_s"))]
    data = [ln for ln in lines if ln[:1].isdigit() and float(ln.split(",")[0]) <= 1.6]  # 0.5 s hold, a ramp
    cyc = tmp_path / "static_copy.csv"
    cyc.write_text("\n".join(head + data) + "\n")
    out = tmp_path / "s"
    argv = ["size", "-a", "dc_pump", "-c", str(cyc), "--grid", "pump.displacement=18:18:1", "-o", str(out)]
    assert main(argv) == 0
    first = pd.read_csv(out / "sweep.csv")
    capsys.readouterr()
    (chunk,) = (out / "chunks").glob("*__*__*.json")
    stamp = chunk.stat().st_mtime_ns
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "resuming, 1 of 1 chunks already done" in err and "stale" not in err
    assert chunk.stat().st_mtime_ns == stamp
    halved = [",".join([f.split(",")[0], f"{0.5 * float(f.split(',')[1]):.6f}", *f.split(",")[2:]]) for f in data]
    cyc.write_text("\n".join(head + halved) + "\n")
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert "stale" in err and f"cycle 'static_loading': file {cyc.resolve()}" in err and "resuming" not in err
    assert not chunk.exists()
    second = pd.read_csv(out / "sweep.csv")
    assert second.actuator_work_J[0] < 0.75 * first.actuator_work_J[0]  # half the angle, about half the work
    man = json.loads((out / "manifest.json").read_text())
    from effcompare.params import sha256

    assert man["inputs_sha256"][str(cyc.resolve())] == sha256(cyc)
