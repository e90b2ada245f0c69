"""Property test: a sweep's row equals the single run of that design, and the balance closes.

Cycles and parameter sets are generated at random (ramps at different rates, holds, reversals,
travelling speeds 0-35 km/h, engine speeds 800-2600 rpm; pump, charge pump, accumulator, tire
wind-up and friction across their allowed ranges). Each generated design runs twice: as a
variant of a batch without time series (what ``size`` runs: no landing on output samples) and
alone with time series (what ``simulate`` runs: steps land on every 10 ms sample). The two take
different steps, so they agree at the error control's level, not bitwise:

- every energy category within ``CATEGORY_TOL`` (0.2 %) of the shaft energy: the energy error
  control holds each step's error to rtol (1e-3) of the step's energy throughput, so a run's
  integrals carry at most about 0.1 % of the energy throughput each; two runs, 0.2 %;
- the balance residual within 0.1 % of the shaft energy (``BALANCE_TOL``) in both;
- peak and minimum pressures within 1 bar + 2 %, the largest tracking error within 0.05 deg + 2 %:
  the batch samples its extrema at its own (longer) steps;
- the same status, unless the design sits on a limit's boundary (smallest margin within 2 %).

The seed is printed with every failure; ``EFFCOMPARE_PROPERTY_SEED=<n>`` replays it, and
``EFFCOMPARE_PROPERTY_SEED=random`` draws a new one (the default is fixed, so CI is reproducible).
"""

from __future__ import annotations

import math
import os
import random

import numpy as np
import pytest

from effcompare import cases as study
from effcompare.cycles import Cycle
from effcompare.mechanics import MODELS
from effcompare.params import broadcast_batch
from effcompare.solver import SolverOptions, run

pytestmark = pytest.mark.slow

# a fixed default, so that a CI run is reproducible; EFFCOMPARE_PROPERTY_SEED=random draws a new one
_SEED_ENV = os.environ.get("EFFCOMPARE_PROPERTY_SEED", "20261217").strip()
SEED = random.SystemRandom().randrange(2**31) if _SEED_ENV == "random" else int(_SEED_ENV)
CATEGORY_TOL = 2e-3
# Extrema are sampled at accepted step points: a sweep's steps (up to 50 ms) can fall either side
# of a short pressure peak that the recorded run's 10 ms samples catch (seen: 245.0 against
# 247.2 bar on a travelling reversal), so pressures agree within 1 bar + 2 % of the value
PRESSURE_TOL_BAR = 1.0
PRESSURE_TOL_REL = 0.02
BALANCE_TOL = 1e-3
ROWS = 12  # rows and seconds of every generated cycle (run pads them to one program's shape)
DURATION = 5.0
CATEGORIES = ["actuator_work_J", "loss_pump_volumetric_J", "loss_pump_torque_J", "loss_throttling_J", "loss_relief_J",
              "loss_charge_J", "loss_line_J", "loss_friction_J", "loss_electric_J", "loss_mechanical_J",
              "stored_energy_change_J"]


def random_cycle(rng: np.random.Generator, travelling: bool, name: str) -> Cycle:
    """A cycle of ramps (5-40 deg/s), holds and reversals between +-35 deg, ROWS rows over DURATION s."""
    gaps = rng.uniform(0.2, 1.0, ROWS - 1)
    t = np.concatenate([[0.0], np.cumsum(gaps)])
    t *= DURATION / t[-1]
    angle = [0.0]
    for dt in np.diff(t):
        if rng.random() < 0.35:  # a hold
            angle.append(angle[-1])
        else:  # a ramp at a random rate, towards a random side
            rate = rng.uniform(5.0, 40.0)
            target = angle[-1] + rng.choice([-1.0, 1.0]) * rate * dt
            angle.append(float(np.clip(target, -35.0, 35.0)))
    angle[1] = 0.0  # start from a short hold at straight ahead
    n = t.size
    if travelling:
        v = rng.uniform(3.0, 35.0) / 3.6
        speed = np.full(n, v) if rng.random() < 0.5 else np.linspace(v, rng.uniform(3.0, 35.0) / 3.6, n)
    else:
        speed = np.zeros(n)
    rpm = rng.uniform(800.0, 2600.0)
    return Cycle(
        name=name, source=f"generated (seed {SEED})", mechanics="three_dof" if travelling else "one_dof",
        time=t, articulation_cmd=np.radians(np.asarray(angle)), speed=speed,
        engine_speed=np.full(n, rpm * math.pi / 30.0), base_torque=np.zeros(n), tire_friction=np.full(n, np.nan),
        path=None, header={},
    )


def random_designs(rng: np.random.Generator, k: int) -> dict[str, np.ndarray]:
    """k dc_pump designs across the parameter files' allowed ranges (SI)."""
    cc = 1e-6 / (2.0 * math.pi)  # cm^3/rev -> m^3/rad
    return {
        "pump.displacement": rng.uniform(8.0, 30.0, k) * cc,
        "charge_pump.displacement": rng.uniform(3.0, 9.0, k) * cc,
        "low_pressure.accumulator_volume": np.where(rng.random(k) < 0.4, 0.0, rng.uniform(0.1, 1.0, k) * 1e-3),
        "tires.windup_angle": np.radians(rng.uniform(0.3, 2.0, k)),
        "tires.friction_standstill": rng.uniform(0.45, 0.9, k),
    }


def _row(case, design, out, i=None):
    import jax

    if i is not None:
        out = jax.tree_util.tree_map(lambda a: np.asarray(a)[i] if np.ndim(a) else a, out)
    ps = case.paramset.with_overrides({k: float(v) for k, v in design.items()}, where="si")
    return study.summarize(study.Case(case.arch_label, case.arch, ps, case.cycle), out)


@pytest.mark.parametrize("travelling", [False, True], ids=["standstill", "travelling"])
def test_batch_row_equals_single_run(travelling):
    rng = np.random.default_rng(SEED + int(travelling))
    cycles = [random_cycle(rng, travelling, f"generated_{i}") for i in range(2)]
    k = 3
    points = random_designs(rng, k)
    base = study.resolve_case("dc_pump", "static_loading")
    mech = MODELS[cycles[0].mechanics]
    sweep = SolverOptions(record=False)
    single = SolverOptions()
    failures = []
    for cycle in cycles:
        case = study.Case(base.arch_label, base.arch, base.paramset, cycle)
        batch, _ = broadcast_batch(base.paramset.tree(), points)
        outs = run(base.arch, mech, batch, cycle, sweep, batched=True)
        for i in range(k):
            design = {p: v[i] for p, v in points.items()}
            b = _row(case, design, outs, i)
            tree = base.paramset.with_overrides({p: float(v) for p, v in design.items()}, where="si").tree()
            s = _row(case, design, run(base.arch, mech, tree, cycle, single))
            where = (f"seed {SEED}, {cycle.name} ({'travelling' if travelling else 'standstill'}, "
                     f"{np.degrees(cycle.articulation_cmd).round(1).tolist()} deg at {cycle.time.round(2).tolist()} s, "
                     f"{cycle.speed[0] * 3.6:.1f} km/h, {cycle.engine_speed[0] * 30 / math.pi:.0f} rpm), design "
                     + ", ".join(f"{p}={v:.4g}" for p, v in design.items()))
            shaft = max(abs(s["shaft_energy_J"]), 1.0)
            for r, label in ((b, "batch"), (s, "single")):
                if abs(r["balance_residual_J"]) > BALANCE_TOL * max(abs(r["shaft_energy_J"]), 1.0):
                    failures.append(f"{label} balance residual {r['balance_residual_J']:.3g} J of "
                                    f"{r['shaft_energy_J']:.1f} J: {where}")
            for col in ["shaft_energy_J", *CATEGORIES]:
                if abs(b[col] - s[col]) > CATEGORY_TOL * shaft:
                    failures.append(f"{col}: batch {b[col]:.2f} J, single {s[col]:.2f} J "
                                    f"(shaft {s['shaft_energy_J']:.1f} J): {where}")
            for col in ("peak_pressure_bar", "min_low_pressure_bar"):
                if abs(b[col] - s[col]) > PRESSURE_TOL_BAR + PRESSURE_TOL_REL * abs(s[col]):
                    failures.append(f"{col}: batch {b[col]:.2f}, single {s[col]:.2f}: {where}")
            if abs(b["tracking_max_deg"] - s["tracking_max_deg"]) > 0.05 + 0.02 * s["tracking_max_deg"]:
                failures.append(f"tracking_max_deg: batch {b['tracking_max_deg']:.3f}, single "
                                f"{s['tracking_max_deg']:.3f}: {where}")
            # a design on a limit's boundary (smallest margin within 2 %: e.g. 1 bar of a 274 bar
            # relief opening, 0.06 deg of a 3 deg requirement) may fall either side of it
            boundary = min(abs(b["margin"]), abs(s["margin"])) < 0.02
            if b["status"] != s["status"] and not boundary:
                failures.append(f"status: batch {b['status']} ({b['reason']}), "
                                f"single {s['status']} ({s['reason']}): {where}")
    assert not failures, f"{len(failures)} mismatches (replay with EFFCOMPARE_PROPERTY_SEED={SEED}):\n" + "\n".join(
        failures
    )


def test_stiff_tire_without_accumulator_closes_the_balance():
    """static_loading with a stiff tire (0.3 deg wind-up) and no low-pressure accumulator: steep
    relief and check-valve events. Run as a sweep runs it (no time series, steps up to 50 ms) and
    as ``simulate`` runs it, the balance closes within 0.1 % of the shaft energy in both and the
    two agree within CATEGORY_TOL per category. (With the energies integrated by Simpson's rule
    at a Hermite midpoint outside the error control, this case left -1.8 % of the shaft energy as a sweep runs it.)"""
    sets = {"tires.windup_angle": "0.3 deg", "low_pressure.accumulator_volume": "0 L"}
    case = study.resolve_case("dc_pump", "static_loading", sets)
    tree = case.paramset.tree()
    rows = {
        tag: study.summarize(case, run(case.arch, case.mechanics, tree, case.cycle, opts))
        for tag, opts in (("sweep", SolverOptions(record=False)), ("single", SolverOptions()))
    }
    for tag, r in rows.items():
        assert abs(r["balance_residual_J"]) < BALANCE_TOL * r["shaft_energy_J"], (tag, r["balance_residual_J"])
    shaft = rows["single"]["shaft_energy_J"]
    for col in ["shaft_energy_J", *CATEGORIES]:
        assert abs(rows["sweep"][col] - rows["single"][col]) <= CATEGORY_TOL * shaft, (
            col,
            rows["sweep"][col],
            rows["single"][col],
        )
