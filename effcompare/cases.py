"""Study runner: resolve inputs, run the simulation, turn its arrays into the contract's rows.

Everything here is host-side bookkeeping around the one pure entry point in ``simulate``.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import os
import platform
import re
import subprocess
import sys
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from . import __version__
from .architectures.registry import as_architecture, build, resolve_architecture  # noqa: F401
from .columns import EXTRA_COLUMNS, MIX_COLUMNS, SUMMARY_COLUMNS
from .cycles import Cycle, as_cycle, resolve_cycle  # noqa: F401
from .energy import BALANCE_TOLERANCE, CATEGORIES, balance_ok
from .errors import InputError
from .limits import check, extrema_metrics
from .mechanics import MODELS
from .params import ParamSet, sha256
from .rundir import atomic_write_text
from .solver import COMPILER_OPTIONS, SolverOptions, run

if TYPE_CHECKING:
    from .architectures.base import Architecture
    from .mechanics import Mechanics

# what a run of one case gives: (summary row, time-series frame or None when not recorded, raw result)
CaseResult = tuple[dict[str, Any], pd.DataFrame | None, dict[str, Any]]

DEFAULT_CYCLES = ("static_loading", "lane_change_20kmh", "short_loading")

LIMITATIONS = [
    "Losses of the DC pump come from a synthetic loss map (architectures/data/pump_loss_map_18cc.csv, "
    "generated from a Wilson/McCandlish-Dorey model): its shape is typical of an 18 cm^3/rev axial piston "
    "unit but it is not a measured map.",
    "Numbers marked 'assumption' in the parameter tables were chosen by engineering judgement where the "
    "reference study gives none; tire, friction and relief values set the absolute pressures and energies.",
    "Fuel comes from a synthetic BSFC map of a 55 kW diesel (architectures/data/engine_bsfc_map_55kw.csv, "
    "min 223 g/kWh, anchored to the Kubota V3307-DI-T figures; engine.model = willans is the alternative), "
    "not a measured map; with the governed engine (engine.governor) fuel is read at the actual speed and torque, "
    "steering fuel being the machine's fuel less that of the same engine without the steering load, and the "
    "cycles' base torques (traction, lifting) are assumptions stated in each cycle file.",
    "The engine governor is a droop law limited by the full-load curve, without actuator lag.",
    "Mechanics: 1-DOF standstill (rear frame fixed) or 3-DOF travelling at a prescribed speed with linear "
    "tires bounded by friction; no roll, no load transfer, no tire relaxation length.",
    "Hydraulic temperature, bulk modulus and viscosity are constant over the cycle.",
]


def default_cycles() -> list[str]:
    """The default comparison's cycles (DEFAULT_CYCLES) that are built in."""
    from .cycles import builtin_cycles

    have = builtin_cycles()
    return [c for c in DEFAULT_CYCLES if c in have]


# the savings against a baseline: (column, the row's quantity it compares)
SAVINGS = (
    ("shaft_energy_saving_pct", "shaft_energy_J"),
    ("fuel_saving_pct", "fuel_g"),
    ("machine_fuel_saving_pct", "machine_fuel_g"),
)
DEFAULT_BASELINE = "valve_hydrostatic"
# the governed engine's energies: they add up over a working hour as the summary's energies do
ENGINE_ENERGY_COLUMNS = (
    "engine_brake_energy_J",
    "engine_base_work_J",
    "engine_kinetic_energy_change_J",
    "engine_balance_residual_J",
)

TIMESERIES_COMMON = (
    "time_s",
    "articulation_cmd_deg",
    "articulation_deg",
    "articulation_rate_deg_s",
    "speed_kmh",
    "engine_speed_rpm",
    "actuator_position_m",
    "actuator_velocity_m_s",
    "actuator_force_N",
    "shaft_power_W",
    "fuel_rate_g_s",
    *(f"loss_{c}_W" for c in CATEGORIES),
)
TIMESERIES_HYDRAULIC = ("p_A_bar", "p_B_bar", "pump_flow_lpm")
TIMESERIES_TRAVEL = (
    "yaw_rate_deg_s",
    "lateral_velocity_m_s",
    "slip_front_deg",
    "slip_rear_deg",
    "tire_force_front_N",
    "tire_force_rear_N",
)


@dataclasses.dataclass
class Case:
    """One architecture on one cycle, resolved and ready to run."""

    arch_label: str
    arch: Any
    paramset: ParamSet
    cycle: Cycle

    @property
    def mechanics(self) -> Mechanics:
        return MODELS[self.cycle.mechanics]


def resolve_case(
    arch_ref: str | os.PathLike[str] | ParamSet | Architecture,
    cycle_ref: str | os.PathLike[str] | Cycle | pd.DataFrame,
    sets: Mapping[str, str] | None = None,
) -> Case:
    """A case from an architecture (name, parameter file, ParamSet or architecture object) and a
    cycle (name, file, log, Cycle or DataFrame), with ``sets`` overriding parameters."""
    arch, ps = as_architecture(arch_ref)
    if sets:
        ps = ps.with_overrides(sets)
        arch = build(ps)
    return Case(ps.name, arch, ps, as_cycle(cycle_ref))


def _finite(x) -> float:
    x = float(x)
    return x if math.isfinite(x) else float("nan")


def summarize(case: Case, out: Mapping, variant: int = 0) -> dict:
    """One summary.csv row from a single-variant result (numpy arrays)."""
    ps, cyc = case.paramset, case.cycle
    integ = out["integrals"]
    ext = out["extrema"]
    shaft = float(integ["shaft"])
    actuator = float(integ["actuator"])
    losses = {c: float(integ[f"loss_{c}"]) for c in CATEGORIES}
    stored = float(out["stored_end"] - out["stored_start"])
    residual = shaft - actuator - sum(losses.values()) - stored
    duration = float(out["duration"])
    density = ps.value("engine.fuel_density")  # kg/m^3
    fuel_kg = float(integ["fuel_steering"])
    hydraulic = bool(case.arch.hydraulic)
    metrics = {k: _finite(v) for k, v in extrema_metrics(ext, hydraulic=hydraulic).items()}
    metrics["tracking_rms_deg"] = math.degrees(math.sqrt(max(float(integ["tracking_sq"]), 0.0) / duration))
    _, margin, limit = check(case.arch.all_limits, metrics, ps)
    # the reasons through the architecture's method: its declared limits unless a class adds its own
    reasons = case.arch.feasibility(metrics, ps)
    solver = out.get("solver", {})
    nan = float("nan")
    governed = "engine_brake" in integ  # the governed engine's balance: brake = base + shaft + kinetic change
    if governed:
        brake, base_work = float(integ["engine_brake"]), float(integ["engine_base"])
        kinetic = float(out["engine_kinetic_end"] - out["engine_kinetic_start"])
        # the stall's term is 0 unless the speed fell below engine.STALL_SPEED (Engine.stall_faded);
        # P_shaft / max(omega, MIN_SPEED) at omega < MIN_SPEED is in it too
        engine_residual = brake - base_work - shaft - kinetic - float(integ.get("engine_stall", 0.0))
    else:
        brake = base_work = kinetic = engine_residual = nan
    if not bool(out["finite"]):
        status, reason = "failed", "the simulation diverged (non-finite state)"
        if bool(solver.get("stalled", False)):
            reason = (
                f"the adaptive step control stalled at t = {float(solver['stalled_at']):.4g} s (more steps than "
                "max_steps_per_sample in one output interval): the model is too stiff or discontinuous there"
            )
    else:
        if not balance_ok(shaft, residual):
            status = "failed"
            reason = (
                f"energy balance residual {residual:.4g} J is {abs(residual) / max(abs(shaft), 1.0):.2%} "
                f"of the shaft energy (limit {BALANCE_TOLERANCE:.1%})"
            )
        elif governed and not balance_ok(brake, engine_residual):
            status = "failed"
            reason = (
                f"engine energy balance residual {engine_residual:.4g} J is "
                f"{abs(engine_residual) / max(abs(brake), 1.0):.2%} of the engine's brake work "
                f"(limit {BALANCE_TOLERANCE:.1%})"
            )
        elif reasons:
            status, reason = "infeasible", "; ".join(reasons)
        else:
            status, reason = "ok", ""
    row = {
        "architecture": case.arch_label,
        "cycle": cyc.name,
        "variant": variant,
        "status": status,
        "reason": reason,
        "duration_s": duration,
        "shaft_energy_J": shaft,
        "actuator_work_J": actuator,
        **{f"loss_{c}_J": v for c, v in losses.items()},
        "stored_energy_change_J": stored,
        "balance_residual_J": residual,
        "fuel_g": fuel_kg * 1e3,
        "fuel_L": fuel_kg / density * 1e3,
        "machine_fuel_g": float(integ["fuel_machine"]) * 1e3,
        "steering_efficiency": actuator / shaft if shaft != 0 else float("nan"),
        **{k: metrics[k] for k in ("tracking_rms_deg", "tracking_max_deg", "peak_pressure_bar",
                                   "min_low_pressure_bar", "peak_shaft_power_W", "peak_motor_current_A",
                                   "peak_bus_power_W", "peak_motor_voltage_V")},
        "balance_residual_rel": residual / max(abs(shaft), 1.0),
        "fuel_L_per_h": fuel_kg / density * 1e3 * 3600.0 / duration,
        "machine_fuel_L_per_h": float(integ["fuel_machine"]) / density * 1e3 * 3600.0 / duration,
        "engine_overload_Nm": max(_finite(ext["engine_overload"]), 0.0) if "engine_overload" in ext else float("nan"),
        "engine_torque_margin_Nm": -_finite(ext["engine_overload"]) if "engine_overload" in ext else float("nan"),
        "solver_steps": float(solver.get("steps", float("nan"))),
        "solver_rejected_steps": float(solver.get("rejected", float("nan"))),
        "solver_min_step_s": float(solver.get("min_step", float("nan"))),
        "solver_lu_rejections": float(solver.get("lu_rejections", 0)),
        "margin": margin if status != "failed" else float("nan"),
        "limit": limit if status != "failed" else "",
        "engine_speed_min_rpm": metrics.get("engine_speed_min_rpm", nan),
        "engine_droop_max_pct": metrics.get("engine_droop_max_pct", nan),
        "engine_brake_energy_J": brake,
        "engine_base_work_J": base_work,
        "engine_kinetic_energy_change_J": kinetic,
        "engine_balance_residual_J": engine_residual,
        **{col: nan for col, _ in SAVINGS},
        "saving_baseline": "",
    }
    return {k: row[k] for k in SUMMARY_COLUMNS + EXTRA_COLUMNS}


def _saving(baseline: float, value: float) -> float:
    """100 (baseline - value) / baseline [%]; NaN where the baseline is not a positive number."""
    try:
        b, v = float(baseline), float(value)
    except (TypeError, ValueError):
        return float("nan")
    if not (math.isfinite(b) and math.isfinite(v) and b > 0.0):
        return float("nan")
    return 100.0 * (b - v) / b


def resolve_baseline(requested: str | None, architectures: Iterable[str]) -> str | None:
    """The architecture the savings are measured against: ``requested`` (it must be in the
    comparison), or by default (None) ``DEFAULT_BASELINE`` when the comparison has it; an empty
    string or "none": no baseline."""
    labels = list(dict.fromkeys(architectures))
    if requested is None:
        return DEFAULT_BASELINE if DEFAULT_BASELINE in labels else None
    if requested.strip().lower() in ("", "none"):
        return None
    if requested not in labels:
        raise InputError(
            f"--baseline '{requested}' is not one of the compared architectures {', '.join(labels)}",
            key="--baseline",
        )
    return requested


def add_savings(rows: Iterable[dict], baseline: str | None) -> None:
    """Fill each row's savings (``SAVINGS``) against the baseline's row of the same cycle
    (variant 0), in place: 100 (baseline - row) / baseline [%], > 0 where the row needs less.
    Empty (NaN) without a baseline, where either run failed, or where the baseline's quantity
    is not positive; the baseline's own row saves 0."""
    rows = list(rows)
    base = {
        r["cycle"]: r for r in rows if baseline is not None and r["architecture"] == baseline and int(r["variant"]) == 0
    }
    for r in rows:
        b = base.get(r["cycle"])
        usable = b is not None and "failed" not in (b["status"], r["status"])
        for col, key in SAVINGS:
            r[col] = _saving(b[key], r[key]) if usable and b is not None else float("nan")
        r["saving_baseline"] = baseline if b is not None else ""


class _Variant:
    """A parameter set with some SI values replaced (one variant of a sweep), as the limits read
    it: ``value`` gives the variant's own value of a swept path, everything else is the base
    set's (choices, files, sources). What ``ParamSet.with_overrides(..., where="si")`` would give
    the limits, without building a parameter set per variant."""

    def __init__(self, ps, values: Mapping[str, float]):
        self._ps, self._values = ps, values

    def value(self, path: str) -> float:
        return self._values[path] if path in self._values else self._ps.value(path)

    def __getattr__(self, name: str):
        return getattr(self._ps, name)


def _finite_array(x) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    return np.where(np.isfinite(x), x, np.nan)


def summarize_batch(case: Case, out: Mapping, overrides: Mapping[str, np.ndarray], n: int) -> list[dict]:
    """summary.csv rows of the first ``n`` variants of a batched result (numpy arrays with a
    leading variant axis), variant i being ``case`` with ``overrides[path][i]`` (SI) for each swept
    path: the rows ``summarize`` gives for each variant's own parameter set, computed over the
    batch at once. Each limit's margin over the batch (``limits.batch_margins``, thresholds moving
    with the swept paths); a reason's text only for the variants that break a limit."""
    from .architectures.base import Architecture
    from .limits import batch_margins, smallest

    ps, arch = case.paramset, case.arch
    out = {k: (v if not isinstance(v, Mapping) else dict(v)) for k, v in out.items()}

    def cut(a):
        return np.asarray(a)[:n]

    swept = {k: np.asarray(v, dtype=float)[:n] for k, v in overrides.items()}
    if type(arch).feasibility is not Architecture.feasibility:  # its own reasons: one variant at a time
        rows = []
        for i in range(n):
            single = ps.with_overrides({k: float(v[i]) for k, v in swept.items()}, where="si")
            sub = Case(case.arch_label, arch, single, case.cycle)
            rows.append(summarize(sub, _take(out, i)))
        return rows
    integ = {k: cut(v).astype(float) for k, v in out["integrals"].items()}
    ext = {k: cut(v) for k, v in out["extrema"].items()}
    solver = {k: cut(v) for k, v in out.get("solver", {}).items()}
    shaft, actuator = integ["shaft"], integ["actuator"]
    losses = {c: integ[f"loss_{c}"] for c in CATEGORIES}
    stored = cut(out["stored_end"]).astype(float) - cut(out["stored_start"]).astype(float)
    total = 0.0
    for v in losses.values():  # in summarize's order: sum() from 0 over the categories
        total = total + v
    residual = shaft - actuator - total - stored
    duration = cut(out["duration"]).astype(float)
    density = np.broadcast_to(np.asarray(swept.get("engine.fuel_density", ps.value("engine.fuel_density")),
                                         dtype=float), (n,))
    fuel_kg = integ["fuel_steering"]
    hydraulic = bool(arch.hydraulic)
    metrics = {k: _finite_array(np.broadcast_to(v, (n,))) for k, v in extrema_metrics(ext, hydraulic=hydraulic).items()}
    metrics["tracking_rms_deg"] = np.sqrt(np.maximum(integ["tracking_sq"], 0.0) / duration) * (180.0 / math.pi)
    limits = arch.all_limits
    margin_table, names = batch_margins(limits, metrics, ps, swept)
    best, label = smallest(margin_table, names)
    broken_any = np.zeros(n, bool)
    for j, lim in enumerate(limits):  # a limit breaks where its margin says so (NaN: not applicable)
        broken_any |= margin_table[:, j] < 0.0
        if lim.inclusive:
            broken_any |= margin_table[:, j] == 0.0
    finite = cut(out["finite"]).astype(bool)
    stalled = solver["stalled"].astype(bool) if "stalled" in solver else np.zeros(n, bool)
    bal_ok = np.abs(residual) <= BALANCE_TOLERANCE * np.maximum(np.abs(shaft), 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        efficiency = np.where(shaft != 0, actuator / np.where(shaft != 0, shaft, 1.0), np.nan)
    overload = _finite_array(ext["engine_overload"]) if "engine_overload" in ext else None
    nan = float("nan")
    governed = "engine_brake" in integ  # the governed engine's balance, as in summarize
    if governed:
        brake, base_work = integ["engine_brake"], integ["engine_base"]
        kinetic = cut(out["engine_kinetic_end"]).astype(float) - cut(out["engine_kinetic_start"]).astype(float)
        stall = integ["engine_stall"] if "engine_stall" in integ else np.zeros(n)
        engine_residual = brake - base_work - shaft - kinetic - stall
        engine_ok = np.abs(engine_residual) <= BALANCE_TOLERANCE * np.maximum(np.abs(brake), 1.0)
    else:
        brake = base_work = kinetic = engine_residual = np.full(n, nan)
        engine_ok = np.ones(n, bool)

    def col(d, k):
        return d[k].astype(float) if k in d else np.full(n, nan)

    steps, rejected, min_step = col(solver, "steps"), col(solver, "rejected"), col(solver, "min_step")
    lu = solver["lu_rejections"].astype(float) if "lu_rejections" in solver else np.zeros(n)
    rows = []
    for i in range(n):
        if not finite[i]:
            status, reason = "failed", "the simulation diverged (non-finite state)"
            if stalled[i]:
                reason = (
                    f"the adaptive step control stalled at t = {float(solver['stalled_at'][i]):.4g} s (more steps "
                    "than max_steps_per_sample in one output interval): the model is too stiff or discontinuous there"
                )
        elif not bal_ok[i]:
            r, sh = float(residual[i]), float(shaft[i])
            status = "failed"
            reason = (
                f"energy balance residual {r:.4g} J is {abs(r) / max(abs(sh), 1.0):.2%} "
                f"of the shaft energy (limit {BALANCE_TOLERANCE:.1%})"
            )
        elif not engine_ok[i]:
            status = "failed"
            reason = (
                f"engine energy balance residual {float(engine_residual[i]):.4g} J is "
                f"{abs(float(engine_residual[i])) / max(abs(float(brake[i])), 1.0):.2%} of the engine's brake work "
                f"(limit {BALANCE_TOLERANCE:.1%})"
            )
        elif broken_any[i]:
            one = _Variant(ps, {k: float(v[i]) for k, v in swept.items()})
            reasons = check(limits, {k: float(v[i]) for k, v in metrics.items()}, one)[0]
            status, reason = ("infeasible", "; ".join(reasons)) if reasons else ("ok", "")
        else:
            status, reason = "ok", ""
        dens = float(density[i])
        fk, d = float(fuel_kg[i]), float(duration[i])
        machine = float(integ["fuel_machine"][i])
        row = {
            "architecture": case.arch_label,
            "cycle": case.cycle.name,
            "variant": 0,
            "status": status,
            "reason": reason,
            "duration_s": d,
            "shaft_energy_J": float(shaft[i]),
            "actuator_work_J": float(actuator[i]),
            **{f"loss_{c}_J": float(v[i]) for c, v in losses.items()},
            "stored_energy_change_J": float(stored[i]),
            "balance_residual_J": float(residual[i]),
            "fuel_g": fk * 1e3,
            "fuel_L": fk / dens * 1e3,
            "machine_fuel_g": machine * 1e3,
            "steering_efficiency": float(efficiency[i]),
            **{k: float(metrics[k][i]) for k in ("tracking_rms_deg", "tracking_max_deg", "peak_pressure_bar",
                                                 "min_low_pressure_bar", "peak_shaft_power_W", "peak_motor_current_A",
                                                 "peak_bus_power_W", "peak_motor_voltage_V")},
            "balance_residual_rel": float(residual[i]) / max(abs(float(shaft[i])), 1.0),
            "fuel_L_per_h": fk / dens * 1e3 * 3600.0 / d,
            "machine_fuel_L_per_h": machine / dens * 1e3 * 3600.0 / d,
            "engine_overload_Nm": max(float(overload[i]), 0.0) if overload is not None else nan,
            "engine_torque_margin_Nm": -float(overload[i]) if overload is not None else nan,
            "solver_steps": float(steps[i]),
            "solver_rejected_steps": float(rejected[i]),
            "solver_min_step_s": float(min_step[i]),
            "solver_lu_rejections": float(lu[i]),
            "margin": float(best[i]) if status != "failed" else nan,
            "limit": str(label[i]) if status != "failed" else "",
            **{k: float(metrics[k][i]) if k in metrics else nan
               for k in ("engine_speed_min_rpm", "engine_droop_max_pct")},
            "engine_brake_energy_J": float(brake[i]),
            "engine_base_work_J": float(base_work[i]),
            "engine_kinetic_energy_change_J": float(kinetic[i]),
            "engine_balance_residual_J": float(engine_residual[i]),
            **{col: nan for col, _ in SAVINGS},
            "saving_baseline": "",
        }
        rows.append({k: row[k] for k in SUMMARY_COLUMNS + EXTRA_COLUMNS})
    return rows


def _take(tree, i):
    """Variant ``i`` of a batched result (nested dicts of arrays with a leading variant axis)."""
    if isinstance(tree, Mapping):
        return {k: _take(v, i) for k, v in tree.items()}
    return np.asarray(tree)[i] if np.ndim(tree) else tree


# ---------------------------------------------------------------------------- weighted mix
MIX_CYCLE = "weighted_mix"
_STATUS_ORDER = {"ok": 0, "infeasible": 1, "failed": 2}
# columns that add up over a working hour (per-cycle values scaled by share x 3600 s / duration)
_ADDITIVE = tuple(
    c for c in SUMMARY_COLUMNS if c.endswith("_J") or c in ("fuel_g", "fuel_L", "machine_fuel_g")
)
_PER_HOUR = ("fuel_L_per_h", "machine_fuel_L_per_h")  # share-weighted means
_MAXED = ("tracking_max_deg", "peak_pressure_bar", "peak_shaft_power_W", "peak_motor_current_A", "peak_bus_power_W",
          "engine_overload_Nm", "peak_motor_voltage_V", "engine_droop_max_pct")
_MINNED = ("min_low_pressure_bar", "engine_torque_margin_Nm", "engine_speed_min_rpm")


def parse_weights(items: Iterable[str] | None, cycles: Mapping[str, str]) -> dict[str, float] | None:
    """``--weight CYCLE=SHARE`` items -> {cycle name: share of a working hour}, shares adding to 1.

    ``cycles`` maps each accepted spelling (the ``-c`` reference and the cycle's name) to the
    cycle's name. As ``effcompare size`` does: a cycle without a ``--weight`` keeps the equal
    default share 1/n, then the shares are normalised to add up to 1. None when no items.
    """
    items = list(items or [])
    if not items:
        return None
    names = list(dict.fromkeys(cycles.values()))
    weights = {c: 1.0 / len(names) for c in names}
    for item in items:
        if "=" not in item:
            raise InputError(f"--weight '{item}' is not of the form CYCLE=SHARE (e.g. short_loading=0.6)",
                             key="--weight")
        ref, raw = (x.strip() for x in item.split("=", 1))
        if ref not in cycles:
            raise InputError(
                f"--weight '{item}': cycle '{ref}' is not one of the chosen cycles {', '.join(names)}", key="--weight"
            )
        try:
            w = float(raw)
        except ValueError:
            raise InputError(f"--weight '{item}': share '{raw}' is not a number", key="--weight") from None
        if not (math.isfinite(w) and w >= 0):
            raise InputError(
                f"--weight '{item}': share {raw} is not allowed, it must be a finite number >= 0", key="--weight"
            )
        weights[cycles[ref]] = w
    total = sum(weights.values())
    if total <= 0:
        raise InputError("--weight: the shares add up to 0; give at least one cycle a share above 0", key="--weight")
    return {k: v / total for k, v in weights.items()}


def weighted_mix_row(rows: Mapping[str, Mapping], weights: Mapping[str, float]) -> dict:
    """One working hour of a cycle mix from one architecture's per-cycle rows ({cycle: row}).

    Energies and fuel (``*_J``, ``fuel_g``, ``fuel_L``, ``machine_fuel_g``) are per working
    hour: sum of share x 3600 s / cycle duration x the cycle's value; ``duration_s`` is 3600;
    litres per hour are the share-weighted means; peaks are the largest (the lowest for the low
    pressure and the engine's torque margin) over the cycles with a share; ``tracking_rms_deg``
    is the time-weighted RMS. Status is the worst over the cycles with a share, the reason
    names each cycle's reason.
    """
    used = [c for c, w in weights.items() if w > 0]
    missing = [c for c in used if c not in rows]
    if missing:
        raise KeyError(f"no row for cycle(s) {', '.join(missing)}")
    rs = [rows[c] for c in used]
    ws = [weights[c] for c in used]
    worst = max(rs, key=lambda r: _STATUS_ORDER.get(r["status"], 2))
    row = {k: worst.get(k, float("nan")) for k in SUMMARY_COLUMNS + EXTRA_COLUMNS}
    row["cycle"] = MIX_CYCLE
    row["variant"] = worst["variant"]
    row["status"] = worst["status"]
    row["reason"] = "; ".join(f"{c}: {r['reason']}" for c, r in zip(used, rs, strict=False) if r["reason"])
    row["duration_s"] = 3600.0

    def vals(k):
        return [(w, r[k]) for w, r in zip(ws, rs, strict=False) if not (isinstance(r[k], float) and math.isnan(r[k]))]

    for k in _ADDITIVE + ENGINE_ENERGY_COLUMNS:
        row[k] = sum(w * 3600.0 / r["duration_s"] * r[k] for w, r in zip(ws, rs, strict=False))
    for k in _PER_HOUR:
        row[k] = sum(w * x for w, x in vals(k)) if vals(k) else float("nan")
    for k in _MAXED:
        row[k] = max(x for _, x in vals(k)) if vals(k) else float("nan")
    for k in _MINNED:
        row[k] = min(x for _, x in vals(k)) if vals(k) else float("nan")
    row["tracking_rms_deg"] = math.sqrt(sum(w * r["tracking_rms_deg"] ** 2 for w, r in zip(ws, rs, strict=False)))
    # the mix is held to every cycle's limits: the smallest margin over the cycles, and its limit
    with_margin = [r for r in rs if isinstance(r.get("margin"), float) and not math.isnan(r["margin"])]
    if with_margin:
        tight = min(with_margin, key=lambda r: r["margin"])
        row["margin"], row["limit"] = tight["margin"], tight["limit"]
    shaft = row["shaft_energy_J"]
    row["steering_efficiency"] = row["actuator_work_J"] / shaft if shaft else float("nan")
    row["balance_residual_rel"] = row["balance_residual_J"] / max(abs(shaft), 1.0)
    return row



def weighted_mix_rows(rows: Iterable[Mapping], weights: Mapping[str, float]) -> list[dict]:
    """A ``weighted_mix`` row per architecture (variant 0 of each cycle) for ``mix.csv``."""
    by_arch: dict[str, dict[str, Mapping]] = {}
    for r in rows:
        if int(r["variant"]) == 0:
            by_arch.setdefault(r["architecture"], {})[r["cycle"]] = r
    label = ";".join(f"{c}={w:.6g}" for c, w in weights.items())
    out = []
    for per_cycle in by_arch.values():
        row = weighted_mix_row(per_cycle, weights)
        row["weights"] = label
        out.append({k: row[k] for k in MIX_COLUMNS})
    return out


def timeseries_frame(case: Case, out: Mapping) -> pd.DataFrame:
    s = out["series"]
    cols = {c: c for c in TIMESERIES_COMMON}  # column -> signal
    if case.arch.hydraulic:
        cols.update((c, c) for c in TIMESERIES_HYDRAULIC)
    cols.update(case.arch.extra_columns)
    if case.cycle.mechanics in ("three_dof", "switching"):
        cols.update((c, c) for c in TIMESERIES_TRAVEL)
    cols.update((k, k) for k in ("machine_fuel_rate_g_s", "engine_overload_Nm", "stored_energy_J", "tracking_error_deg",
                                 "engine_speed_set_rpm", "engine_torque_Nm", "engine_droop_pct") if k in s)
    return pd.DataFrame({c: np.asarray(s[key]) for c, key in cols.items()})


def _run_group(cases: list[Case], options: SolverOptions):
    """The cycles of one architecture (same parameters) in one vmapped call: one compiled program,
    on a ``Union`` of the mechanics models when the cycles' mechanics differ. One cycle: the
    program of ``simulate_case`` (``solver.run``), so that ``simulate`` and a run of one case in
    the same process share one compiled program instead of two (a vmap over one cycle is another)."""
    from .mechanics import UNION
    from .solver import run, run_cycles

    first = cases[0]
    if len(cases) == 1:
        return [run(first.arch, first.mechanics, first.paramset.tree(), first.cycle, options)]
    mechs = {c.cycle.mechanics for c in cases}
    mech = first.mechanics if len(mechs) == 1 else UNION
    return run_cycles(first.arch, mech, first.paramset.tree(), [c.cycle for c in cases], options)


def _run_group_logged(cases: list[Case], options: SolverOptions):
    """``_run_group`` on a worker process: its results and the worker's program events
    (effcompare/programs.py), which the manifest reports with the calling process's."""
    from . import programs

    since = programs.mark()
    return _run_group(cases, options), programs.events(since)


def simulate_cases(
    cases: list[Case], options: SolverOptions = SolverOptions(), workers: int = 1
) -> list[CaseResult]:
    """Run many cases; the cycles of one architecture share one vmapped call (mechanics/union.py).

    ``workers`` > 1: the calls run on that many spawned local processes (at most one per call),
    so that their compiles, most of a short comparison's time, run side by side (the cases are
    pickled to the workers and the raw results come back; each worker uses the command line's
    compilation cache). Returns [(row, frame, raw)] in the order of ``cases``.
    """
    results: list = [None] * len(cases)
    groups: dict = {}
    for i, c in enumerate(cases):
        groups.setdefault((id(c.arch), id(c.paramset)), []).append(i)
    # the most expensive batch first, so that the last one to start on a worker is a cheap one:
    # cost ~ simulated seconds over the square root of the architecture's tolerance factor
    # (valve_hydrostatic's 0.1 makes it the slowest per simulated second)
    jobs = sorted(
        groups.values(),
        key=lambda idx: (
            -sum(cases[i].cycle.duration for i in idx)
            / float(cases[idx[0]].arch.tolerance_factor) ** 0.5
        ),
    )
    n = max(1, min(int(workers), len(jobs)))
    if n == 1:
        outs_per_job = [_run_group([cases[i] for i in idx], options) for idx in jobs]
    else:
        from concurrent.futures.process import BrokenProcessPool

        from .workers import spawn_pool

        try:
            with spawn_pool(n) as pool:
                logged = list(
                    pool.map(_run_group_logged, [[cases[i] for i in idx] for idx in jobs], [options] * len(jobs))
                )
            outs_per_job = [outs for outs, _ in logged]
            from . import programs

            for _, events in logged:
                programs.merge(events)
        except BrokenProcessPool as exc:  # a worker could not start (e.g. a calling script without a main guard)
            print(f"effcompare: the worker processes stopped ({exc}); running in this process", file=sys.stderr)
            outs_per_job = [_run_group([cases[i] for i in idx], options) for idx in jobs]
    for idx, outs in zip(jobs, outs_per_job, strict=False):
        for i, out in zip(idx, outs, strict=False):
            row = summarize(cases[i], out)
            frame = timeseries_frame(cases[i], out) if options.record else None
            results[i] = (row, frame, out)
    return results


def simulate_case(case: Case, options: SolverOptions = SolverOptions()) -> CaseResult:
    """Run one variant; returns (summary row, timeseries frame or None, raw result)."""
    out = run(case.arch, case.mechanics, case.paramset.tree(), case.cycle, options)
    row = summarize(case, out)
    frame = timeseries_frame(case, out) if options.record else None
    return row, frame, out


# ---------------------------------------------------------------------------- files
_PLAIN_NAME = re.compile(r"[A-Za-z0-9_]+")


def csv_text(frame: pd.DataFrame) -> str:
    """``frame.to_csv(index=False, float_format="%.10g")``, the same text, written faster where
    the frame is all numbers (the time series: about a third of pandas' time).

    The fast path takes a frame of two or more columns with plain names (letters, digits,
    underscores: nothing the csv format quotes) and numpy float, integer or bool columns: floats
    as ``"%.10g" % value`` and NaN as an empty cell, as pandas writes them, integers and bools as
    ``str``. Anything else (text cells, which may need quoting; one column, whose empty cell pandas
    quotes) goes to pandas."""
    names = list(frame.columns)
    if len(names) < 2 or not all(isinstance(c, str) and _PLAIN_NAME.fullmatch(c) for c in names):
        return frame.to_csv(index=False, float_format="%.10g")
    cells = []
    for c in names:
        col = frame[c]
        if not isinstance(col.dtype, np.dtype) or col.dtype.kind not in "fiub":
            return frame.to_csv(index=False, float_format="%.10g")
        values = col.to_numpy().tolist()
        if col.dtype.kind == "f":
            # "%" as pandas applies float_format, so that the text is the same by construction
            cells.append(["" if v != v else "%.10g" % v for v in values])  # noqa: UP031
        else:
            cells.append([str(v) for v in values])
    lines = [",".join(names), *(",".join(r) for r in zip(*cells, strict=True)), ""]
    return os.linesep.join(lines)


def atomic_write_csv(path: Path, frame: pd.DataFrame) -> None:
    atomic_write_text(path, csv_text(frame))


def git_commit() -> str | None:
    from .paths import SOURCE_ROOT

    if SOURCE_ROOT is None:  # an installed wheel: whatever repository encloses site-packages is not ours
        return None
    try:
        r = subprocess.run(
            ["git", "-C", str(SOURCE_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5
        )
        return r.stdout.strip() or None if r.returncode == 0 else None
    except Exception:
        return None


def new_output_dir(command: str, base: Path = Path("results")) -> Path:
    """``results/COMMAND-YYYYmmdd-HHMMSS`` (``-1``, ``-2``, ... after it where that name is taken:
    written, or claimed by a run of the same second that is still going)."""
    from .rundir import lock_path

    stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    d = base / f"{command}-{stamp}"
    k = 1
    while d.exists() or lock_path(d).exists():
        d = base / f"{command}-{stamp}-{k}"
        k += 1
    return d


TUNED_SOURCE = "tuned by effcompare tune"  # how a tuned parameter's source begins (effcompare/tuning.py)


def controller_gains(
    arch: Architecture, ps: ParamSet, paths: Iterable[str] | None = None
) -> dict[str, dict[str, Any]]:
    """The architecture's controller parameters (``paths``, default ``Architecture.tunable``) as a
    run uses them: {path: {value (in the file's unit), unit, source, origin}}, origin "override"
    (``--set``), "tuned" (a parameter file written by ``effcompare tune``) or "file"."""
    out: dict[str, dict[str, Any]] = {}
    for path in arch.tunable if paths is None else paths:
        p = ps.params.get(path)
        if p is None:
            continue
        origin = "override" if p.origin == "--set" else "tuned" if p.source.startswith(TUNED_SOURCE) else "file"
        value = np.asarray(p.value, dtype=float)
        out[path] = {"value": float(value) if value.ndim == 0 else value.tolist(), "unit": p.unit,
                     "source": p.source, "origin": origin}
    return out


def controller_description(arch: Architecture, ps: ParamSet) -> dict:
    """Which controller a case runs with (the manifest's ``controllers``): the architecture's
    ``control.schedule`` choice where it has one ("tuned", or "fixed": the hand-set gains) and the
    gains it runs with (``controller_gains``: every ``tunable`` parameter, or with "fixed" those it
    declares ``hand_set_gains``)."""
    schedule = ps.choices.get("control.schedule")
    return {"schedule": schedule.value if schedule is not None else None,
            "gains": controller_gains(arch, ps, tunable_paths(arch, ps))}


def tunable_paths(arch: Architecture, ps: ParamSet) -> tuple[str, ...]:
    """The controller parameters that act in this parameter set: the architecture's ``tunable``
    ones, or with ``control.schedule = "fixed"`` those it declares ``hand_set_gains``."""
    schedule = ps.choices.get("control.schedule")
    paths = tuple(arch.tunable)
    if schedule is not None and schedule.value == "fixed" and arch.hand_set_gains is not None:
        paths = tuple(arch.hand_set_gains)
    return paths


def manifest(
    argv: Iterable[str], cases: list[Case], options: SolverOptions, started: str, extra: dict | None = None
) -> dict:
    inputs: dict[str, str] = {}
    params = {}
    controllers = {}
    for c in cases:
        for src in c.paramset.sources:
            inputs[str(src)] = sha256(src)
        for f in c.paramset.files.values():
            inputs[str(f.file)] = sha256(f.file)
        if c.cycle.path is not None:
            inputs[str(c.cycle.path)] = c.cycle.sha256
        params[c.arch_label] = c.paramset.resolved_si()
        controllers[c.arch_label] = controller_description(c.arch, c.paramset)
    import jax

    m = {
        "command_line": list(argv),
        "effcompare_version": __version__,
        "git_commit": git_commit(),
        "started": started,
        "finished": _dt.datetime.now(_dt.UTC).isoformat(),
        "platform": {
            "python": sys.version.split()[0],
            "system": platform.platform(),
            "machine": platform.machine(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
            "xla_compiler_options": dict(COMPILER_OPTIONS),
        },
        "solver": {
            **options.describe(),
            **(
                {
                    "tolerance_factor_by_architecture": {
                        c.arch_label: float(c.arch.tolerance_factor)
                        for c in cases
                        if c.arch is not None
                    }
                }
                if options.method == "adaptive"
                else {}
            ),
            "energy_quadrature": (
                "Simpson's rule on each step (its midpoint on the cubic Hermite interpolant), inside the step"
                if options.method == "adaptive" and options.scheme in ("rodas3", "rodas4")
                else "trapezoidal on step end points, inside the step"
            ),
            "balance_tolerance": BALANCE_TOLERANCE,
        },
        "cycles": {c.cycle.name: c.cycle.describe() for c in cases},
        "inputs_sha256": inputs,
        "parameters_si": params,
        "controllers": controllers,
    }
    if extra:
        m.update(extra)
    return m


def now_utc() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat()


def write_run(
    out_dir: Path, man: dict, rows: list[dict], series: dict[str, pd.DataFrame], mix: list[dict] | None = None
) -> None:
    for name, frame in series.items():
        atomic_write_csv(out_dir / "timeseries" / f"{name}.csv", frame)
    atomic_write_csv(out_dir / "summary.csv", pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS + EXTRA_COLUMNS)))
    if mix is not None:
        atomic_write_csv(out_dir / "mix.csv", pd.DataFrame(mix, columns=list(MIX_COLUMNS)))
    atomic_write_text(out_dir / "manifest.json", json.dumps(man, indent=2, default=str))
