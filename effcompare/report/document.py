"""Write report.md and report.html of a run folder from its loaded files.

The run folder is the only input, read by loading.py into a ``RunData``: ``manifest.json``,
``summary.csv`` and, where present, ``timeseries/<architecture>__<cycle>.csv`` and ``mix.csv``
(``compare --weight``: one working hour of the cycles in the given shares, a row per
architecture). The document is first built as a short list of blocks (headings, paragraphs,
tables, figures) and then rendered twice, as Markdown that references ``figures/<name>.png`` and
as one self-contained HTML file with the PNGs embedded as base64 data URIs and the CSS inline.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
import shlex
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TypeGuard

import numpy as np

from ..columns import STATUSES
from .figures import CATEGORIES, CATEGORY_LABELS, draw_all
from .loading import RunData, load_run

SAVING_COLUMNS = (
    ("shaft_energy_saving_pct", "shaft energy saving [%]"),
    ("fuel_saving_pct", "steering fuel saving [%]"),
    ("machine_fuel_saving_pct", "machine fuel saving [%]"),
)
DEFAULT_LIMITATION = (
    "The manifest lists no limitations: the numbers hold only for the architectures, cycles and "
    "parameter values recorded in this report, as computed by the model and solver named in the setup."
)


# =============================================================================== formatting
def _isnum(v: object) -> TypeGuard[int | float | np.integer | np.floating]:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool) and math.isfinite(float(v))


def fmt(v: object, decimals: int = 3, scale: float = 1.0) -> str:
    """Fixed decimals; '–' for missing; 3 significant digits when the fixed form would read 0 and
    the value is within three decades of the last digit shown (a 0.04 J loss in a kJ column reads
    4e-05); below that, 0 (the smooth valve laws leave losses like 1.8e-55 kJ where a valve never
    opens: rounding, not energy)."""
    if not _isnum(v):
        return "–"
    x = float(v) * scale
    s = f"{x:.{decimals}f}"
    if x != 0 and float(s) == 0:
        s = f"{x:.3g}" if abs(x) >= 10.0 ** -(decimals + 3) else f"{0.0:.{decimals}f}"
    return s


def kj(v: object) -> str:
    return fmt(v, 3, 1e-3)


def _value_text(v) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, (int, str)):
        return str(v)
    return json.dumps(v)


def _status_cell(row):
    status = str(row.get("status", ""))
    return status if status == "ok" else [("b", status.upper())]


def _row_class(row) -> str | None:
    status = str(row.get("status", ""))
    return None if status == "ok" else f"status-{status}"


def _pct(part, whole) -> float:
    return float(100.0 * part / whole) if _isnum(part) and _isnum(whole) and whole != 0 else float("nan")


# =============================================================================== document
# a run of text: a string, or a list of str, ("code", s) and ("b", s) pieces; ``object`` because the
# callers build these lists as literals of mixed pieces (inferred list[object]) and the renderers
# tell the pieces apart by isinstance
Run = object


class Doc:
    """Blocks: ("h", level, text) ("p", runs) ("ul", [runs]) ("table", header, rows, classes, note)
    ("fig", path, caption, number). Runs: a string, or a list of str / ("code", s) / ("b", s)."""

    def __init__(self):
        self.blocks = []

    def h(self, level: int, text: str) -> None:
        self.blocks.append(("h", level, text))

    def p(self, *runs: Run) -> None:
        self.blocks.append(("p", list(runs)))

    def ul(self, items: Sequence[Run | list[Run]]) -> None:
        if items:
            self.blocks.append(("ul", [it if isinstance(it, list) else [it] for it in items]))

    def table(
        self, header: Sequence[str], rows: Sequence[Sequence[Run]], classes: Sequence[str | None] | None = None
    ) -> None:
        self.blocks.append(("table", header, rows, classes or [None] * len(rows)))

    def fig(self, path: str | os.PathLike[str], caption: str, number: int) -> None:
        self.blocks.append(("fig", Path(path), caption, number))


def _setup(doc: Doc, run: RunData):
    m = run.manifest
    doc.h(2, "Setup")
    cmd = m.get("command_line")
    items = [
        ["Command line: ", ("code", shlex.join(str(c) for c in cmd) if cmd else "not recorded")],
        ["effcompare version: ", ("code", str(m.get("effcompare_version", "not recorded")))],
        ["Git commit: ",
         ("code", str(m["git_commit"])) if m.get("git_commit") else "not recorded (not run from a git checkout)"],
        [f"Started: {m.get('started', 'not recorded')}; finished: {m.get('finished', 'not recorded')}"],
        ["Run folder: ", ("code", run.dir.resolve().name)],
    ]
    plat = m.get("platform") or {}
    if plat:
        items.append(["Platform: " + "; ".join(f"{k} {_value_text(v)}" for k, v in plat.items())])
    else:
        items.append(["Platform: not recorded"])
    doc.ul(items)
    solver = m.get("solver") or {}
    doc.h(3, "Solver")
    if solver:
        labels = {"method": "method", "step_s": "step [s]", "output_interval_s": "output interval [s]",
                  "rtol": "relative tolerance", "atol_scaled_state": "absolute tolerance (state / its scale)",
                  "first_step_s": "first step [s]", "min_step_s": "smallest step [s]",
                  "energy_quadrature": "energy quadrature", "balance_tolerance": "energy-balance tolerance"}
        rows = []
        for k, v in solver.items():
            text = _value_text(v)
            if k == "balance_tolerance" and _isnum(v):
                text = f"{100 * float(v):g} % of the shaft energy"
            rows.append([labels.get(k, k), text])
        doc.table(["setting", "value"], rows)
    else:
        doc.p("The manifest records no solver settings.")
    doc.h(3, "Duty cycles")
    cyc = m.get("cycles") or {}
    rows = []
    for name in list(cyc) + [c for c in run.cycles if c not in cyc]:
        info = cyc.get(name)
        if info is None:
            rows.append([[("code", name)], "–", "–", "–", "–", "–", "not described in the manifest"])
            continue

        def rng(key, info=info):
            r = info.get(key)
            if isinstance(r, (list, tuple)) and len(r) == 2 and all(_isnum(x) for x in r):
                lo, hi = float(r[0]), float(r[1])
                return f"{lo:g}" if lo == hi else f"{lo:g} to {hi:g}"
            return "–" if r is None else _value_text(r)

        rows.append([[("code", name)], str(info.get("mechanics", "–")), fmt(info.get("duration_s"), 2),
                     rng("speed_kmh"), rng("articulation_deg"), rng("engine_rpm"), str(info.get("source", "–"))])
    doc.table(["cycle", "mechanics", "duration [s]", "speed [km/h]", "articulation command [deg]",
               "engine speed [rpm]", "source"], rows)
    _controllers(doc, m)
    inputs = m.get("inputs_sha256") or {}
    if inputs:
        doc.h(3, "Input files")
        doc.table(["file", "sha256"], [[[("code", str(k))], [("code", str(v))]] for k, v in inputs.items()])
    notes = m.get("notes") or []
    if notes:
        doc.h(3, "Notes")
        doc.ul([str(n) for n in notes])


def _gain_unit(g: dict) -> str:
    unit = str(g.get("unit", ""))
    return "" if unit == "1" else unit  # dimensionless


_ORIGIN_MARK = {"override": " (override, --set)", "tuned": " (tuned by effcompare tune)"}
_SCHEDULE_LABEL = {"tuned": "tuned (scheduled, with its protections)", "fixed": "hand-set (fixed)"}


def _gains_text(gains: dict) -> str:
    return "; ".join(f"{k} = {_value_text(g.get('value'))} {_gain_unit(g)}".rstrip()
                     + _ORIGIN_MARK.get(str(g.get("origin", "file")), "")
                     for k, g in gains.items() if isinstance(g, dict)) or "none declared"


def _controller_label(info: dict) -> str:
    schedule = info.get("schedule")
    if schedule is not None:
        return _SCHEDULE_LABEL.get(str(schedule), str(schedule))
    origins = {str(g.get("origin", "file")) for g in (info.get("gains") or {}).values() if isinstance(g, dict)}
    return ("the parameter file's values" if origins <= {"file"} else "tuned values" if origins == {"tuned"}
            else "values from several origins")


def gains_lines(manifest: dict) -> list[str]:
    """One line per architecture naming the controller and the gains the run used (the
    manifest's ``controllers``), overrides and tuned values marked."""
    ctl = manifest.get("controllers")
    if not isinstance(ctl, dict):
        return []
    return [f"{arch} ({_controller_label(info)}): {_gains_text(info.get('gains') or {})}"
            for arch, info in ctl.items() if isinstance(info, dict)]


def _controllers(doc: Doc, m: dict) -> None:
    """Which controller and gains each architecture ran with (the manifest's ``controllers``)."""
    ctl = m.get("controllers") or {}
    doc.h(3, "Controllers")
    if not ctl:
        doc.p("The manifest records no controller gains.")
        return
    rows = []
    for arch, info in ctl.items():
        info = info if isinstance(info, dict) else {}
        rows.append([[("code", str(arch))], _controller_label(info), _gains_text(info.get("gains") or {})])
    doc.table(["architecture", "controller", "gains"], rows)


def _ordered_rows(run: RunData):
    return [(a, c, run.rows0[(a, c)]) for c in run.cycles for a in run.architectures if (a, c) in run.rows0]


def _results(doc: Doc, run: RunData):
    doc.h(2, "Results")
    s = run.summary
    variant_note = ""
    if run.n_variants > 1:
        variant_note = (" Several variants were run per pair; these tables, the comparison and the figures use "
                        "variant 0 (the lowest variant where 0 is absent); the variants are summarised further down.")
    doc.p("One row per architecture and cycle. Rows whose status is not ok are marked; their numbers are shown "
          "as computed but are not used in the comparison." + variant_note)
    ordered = _ordered_rows(run)
    doc.h(3, "Energy over the cycle [kJ]")
    header = ["architecture", "cycle", "status", "shaft energy", "actuator work"]
    header += [CATEGORY_LABELS[c] for c in CATEGORIES]
    header += ["stored change", "residual [% of shaft]"]
    rows, classes = [], []
    for a, c, r in ordered:
        rows.append([[("code", a)], [("code", c)], _status_cell(r), kj(r["shaft_energy_J"]), kj(r["actuator_work_J"])]
                    + [kj(r[f"loss_{k}_J"]) for k in CATEGORIES]
                    + [kj(r["stored_energy_change_J"]), fmt(r["balance_residual_rel"], 4, 100.0)])
        classes.append(_row_class(r))
    doc.table(header, rows, classes)

    doc.h(3, "Fuel, efficiency, tracking and pressures")
    extra = [col for col in ("peak_motor_current_A", "peak_bus_power_W") if s[col].notna().any()]
    header = ["architecture", "cycle", "status", "reason", "fuel [g]", "fuel [L/h]", "machine fuel [g]",
              "steering efficiency [%]", "tracking rms [deg]", "tracking max [deg]", "peak pressure [bar]",
              "min low pressure [bar]", "peak shaft power [kW]"]
    header += [{"peak_motor_current_A": "peak motor current [A]", "peak_bus_power_W": "peak bus power [kW]"}[col]
               for col in extra]
    rows, classes = [], []
    for a, c, r in ordered:
        row = [[("code", a)], [("code", c)], _status_cell(r), r.get("reason") or "–", fmt(r["fuel_g"], 2),
               fmt(r["fuel_L_per_h"], 3), fmt(r["machine_fuel_g"], 1), fmt(r["steering_efficiency"], 1, 100.0),
               fmt(r["tracking_rms_deg"], 3), fmt(r["tracking_max_deg"], 3), fmt(r["peak_pressure_bar"], 1),
               fmt(r["min_low_pressure_bar"], 1), fmt(r["peak_shaft_power_W"], 2, 1e-3)]
        if "peak_motor_current_A" in extra:
            row.append(fmt(r["peak_motor_current_A"], 1))
        if "peak_bus_power_W" in extra:
            row.append(fmt(r["peak_bus_power_W"], 2, 1e-3))
        rows.append(row)
        classes.append(_row_class(r))
    doc.table(header, rows, classes)
    doc.p("Steering efficiency is actuator work over shaft energy. Fuel is the engine fuel attributed to the "
          "steering; machine fuel is the whole machine's on the cycle. The low pressure is the lowest pressure "
          "on the low-pressure side (– for non-hydraulic architectures).")

    _engine(doc, run, ordered)
    _savings(doc, run, [(a, c, r) for a, c, r in ordered], "cycle")

    if run.mix is not None:
        _mix(doc, run)

    if run.n_variants > 1:
        doc.h(3, "Variants")
        rows, classes = [], []
        for (a, c), grp in s.groupby(["architecture", "cycle"], sort=False):
            ok = grp[grp["status"] == "ok"]
            counts = ", ".join(f"{(grp['status'] == st).sum()} {st}" for st in STATUSES if (grp["status"] == st).any())
            e = ok["shaft_energy_J"]
            rows.append([[("code", a)], [("code", c)], str(len(grp)), counts,
                         kj(e.min()) if len(e) else "–", kj(e.median()) if len(e) else "–",
                         kj(e.max()) if len(e) else "–"])
            classes.append(None if len(ok) == len(grp) else "status-infeasible")
        doc.table(["architecture", "cycle", "variants", "status counts", "shaft energy min [kJ]",
                   "median [kJ]", "max [kJ]"], rows, classes)


def _baseline(run: RunData) -> str:
    b = run.manifest.get("saving_baseline")
    if isinstance(b, str) and b:
        return b
    col = run.summary["saving_baseline"] if "saving_baseline" in run.summary else None
    if col is not None and col.notna().any():
        named = [str(x) for x in col.dropna() if str(x).strip()]
        return named[0] if named else ""
    return ""


def _savings(doc: Doc, run: RunData, rows, what: str) -> None:
    """Each architecture's savings against the baseline (summary.csv or mix.csv's extension columns)."""
    baseline = _baseline(run)
    have = [r for _, _, r in rows if any(_isnum(r.get(col)) for col, _ in SAVING_COLUMNS)]
    if not baseline or not have:
        return
    doc.h(3, "Savings against the baseline" + (" (mix.csv)" if what == "mix" else ""))
    doc.p("Energy and fuel each architecture saves against ", ("code", baseline), " on the same "
          + ("cycle" if what == "cycle" else "working hour") + ": 100 x (baseline - architecture) / baseline; "
          "> 0 where the architecture needs less. Empty where either run failed.")
    header = ["architecture"] + (["cycle"] if what == "cycle" else []) + ["status"] + [h for _, h in SAVING_COLUMNS]
    out, classes = [], []
    for a, c, r in rows:
        out.append([[("code", a)]] + ([[("code", c)]] if what == "cycle" else []) + [_status_cell(r)]
                   + [fmt(r.get(col), 1) for col, _ in SAVING_COLUMNS])
        classes.append(_row_class(r))
    doc.table(header, out, classes)


def _engine(doc: Doc, run: RunData, ordered) -> None:
    """The engine's speed on each run: its lowest speed and, governed, its largest droop."""
    s = run.summary
    if "engine_droop_max_pct" not in s or not s["engine_droop_max_pct"].notna().any():
        return
    doc.h(3, "Engine speed")
    doc.p("The governed engine (engine.governor = governed): the cycle's engine speed is the governor's set point, "
          "the pumps and the alternator turn at the engine's actual speed. Droop is the largest fall below the set "
          "point over the cycle; a run is infeasible for the engine when it exceeds engine.droop_max. Torque "
          "excess is the largest base plus steering torque above the full-load curve at the actual speed (carried "
          "by the engine's inertia while the speed falls; reported, not a limit).")
    rows, classes = [], []
    for a, c, r in ordered:
        rows.append([[("code", a)], [("code", c)], _status_cell(r), fmt(r.get("engine_speed_min_rpm"), 0),
                     fmt(r.get("engine_droop_max_pct"), 2), fmt(r.get("engine_overload_Nm"), 1)])
        classes.append(_row_class(r))
    doc.table(["architecture", "cycle", "status", "lowest engine speed [rpm]", "largest droop [%]",
               "torque excess [N m]"], rows, classes)


def _mix(doc: Doc, run: RunData):
    """The weighted working hour of mix.csv: energies per hour and fuel per hour, a row per architecture."""
    m = run.mix
    assert m is not None  # the caller checks run.mix
    doc.h(3, "Weighted working hour (mix.csv)")
    weights = run.manifest.get("weights")
    if isinstance(weights, dict) and weights:
        shares = ", ".join(f"{c} {100 * float(w):g} %" for c, w in weights.items() if _isnum(w) and float(w) > 0)
    else:
        shares = str(m["weights"].iloc[0]) if "weights" in m and m["weights"].notna().any() else "not recorded"
    doc.p(f"One working hour of the cycles in these shares of time: {shares}. Each architecture's cycles "
          "(variant 0) are repeated in proportion to their share, so energies are per hour and fuel is in litres "
          "per hour; a row is ok only where every cycle with a share is ok.")
    header = ["architecture", "status", "shaft energy [kWh/h]", "actuator work [kWh/h]"]
    header += [f"{CATEGORY_LABELS[c]} [kWh/h]" for c in CATEGORIES]
    header += ["steering fuel [L/h]", "machine fuel [L/h]", "steering share of machine fuel [%]"]
    rows, classes = [], []
    for _, r in m.sort_values("architecture", kind="stable").iterrows():
        r = r.to_dict()
        share = r["fuel_L_per_h"] / r["machine_fuel_L_per_h"] if _isnum(r.get("machine_fuel_L_per_h")) and \
            r["machine_fuel_L_per_h"] > 0 else float("nan")
        rows.append([[("code", r["architecture"])], _status_cell(r), fmt(r["shaft_energy_J"], 3, 1 / 3.6e6),
                     fmt(r["actuator_work_J"], 3, 1 / 3.6e6)]
                    + [fmt(r[f"loss_{k}_J"], 3, 1 / 3.6e6) for k in CATEGORIES]
                    + [fmt(r["fuel_L_per_h"], 3), fmt(r.get("machine_fuel_L_per_h"), 2), fmt(share, 1, 100.0)])
        classes.append(_row_class(r))
    doc.table(header, rows, classes)
    ok = m[(m["status"] == "ok") & m["fuel_L_per_h"].notna()].sort_values("fuel_L_per_h", kind="stable")
    if len(ok) >= 2:
        b, s = ok.iloc[0], ok.iloc[1]
        doc.p(("code", b["architecture"]), f" burns the least steering fuel over the working hour, "
               f"{fmt(b['fuel_L_per_h'], 3)} L/h, {fmt(s['fuel_L_per_h'] - b['fuel_L_per_h'], 3)} L/h "
               f"({fmt(_pct(s['fuel_L_per_h'] - b['fuel_L_per_h'], s['fuel_L_per_h']), 1)} %) less than ",
               ("code", s["architecture"]), ".")
    elif len(ok) == 0:
        doc.p("No architecture is ok on every cycle of the mix, so the mix is not compared.")
    ordered = m.sort_values("architecture", kind="stable")
    mix_rows = [(r["architecture"], r["cycle"], r.to_dict()) for _, r in ordered.iterrows()]
    _savings(doc, run, mix_rows, "mix")


def _reading(doc: Doc, run: RunData):
    doc.h(2, "Reading the numbers")
    items = []
    for cycle in run.cycles:
        rows = {a: run.rows0[(a, cycle)] for a in run.architectures if (a, cycle) in run.rows0}
        ok = {a: r for a, r in rows.items() if r["status"] == "ok" and _isnum(r["shaft_energy_J"])}
        runs: list = [("b", cycle), ": "]
        if not ok:
            runs.append("no architecture finished this cycle ok, so nothing is compared.")
        else:
            ranked = sorted(ok, key=lambda a: ok[a]["shaft_energy_J"])
            best = ranked[0]
            e0 = ok[best]["shaft_energy_J"]
            if len(ranked) == 1:
                runs += [("code", best),
                         f" is the only architecture that finished ok; it takes {kj(e0)} kJ of shaft energy."]
            else:
                second = ranked[1]
                e1 = ok[second]["shaft_energy_J"]
                runs += [("code", best), f" takes the least shaft energy, {kj(e0)} kJ, which is {kj(e1 - e0)} kJ "
                         f"({fmt(_pct(e1 - e0, e1), 1)} %) less than ", ("code", second), f" ({kj(e1)} kJ)"]
                if len(ranked) > 2:
                    worst = ranked[-1]
                    runs += ["; the most is ", ("code", worst), f" with {kj(ok[worst]['shaft_energy_J'])} kJ"]
                runs.append(".")
            for a in ranked:
                r = ok[a]
                losses = {k: r[f"loss_{k}_J"] for k in CATEGORIES if _isnum(r[f"loss_{k}_J"])}
                runs += [" ", ("code", a), ": "]
                if losses and max(losses.values()) > 0:
                    top = max(losses, key=lambda k: losses[k])
                    runs.append(f"largest loss {CATEGORY_LABELS[top]}, {kj(losses[top])} kJ "
                                f"({fmt(_pct(losses[top], r['shaft_energy_J']), 1)} % of its shaft energy)")
                else:
                    runs.append("no losses recorded")
                if _isnum(r["steering_efficiency"]):
                    runs.append(f", steering efficiency {fmt(r['steering_efficiency'], 1, 100.0)} %")
                if _isnum(r["fuel_g"]):
                    runs.append(f", steering fuel {fmt(r['fuel_g'], 2)} g")
                runs.append(".")
        for a, r in rows.items():
            if r["status"] != "ok":
                why = r.get("reason") or "no reason recorded"
                runs += [" Not compared: ", ("code", a), f" ({r['status']}: {why})."]
        items.append(runs)
    doc.ul(items)
    rel = run.summary.loc[run.summary["status"] == "ok", "balance_residual_rel"].abs()
    tol = (run.manifest.get("solver") or {}).get("balance_tolerance")
    if rel.notna().any():
        text = (f"The energy balance (shaft energy = actuator work + losses + stored-energy change + residual) "
                f"closes to within {fmt(rel.max(), 4, 100.0)} % of the shaft energy on every ok run")
        text += f" (tolerance {100 * float(tol):g} %)." if tol is not None and _isnum(tol) else "."
        doc.p(text)


def _figures(doc: Doc, figures):
    doc.h(2, "Figures")
    if not figures:
        doc.p("No figure could be drawn from this run folder.")
    for i, f in enumerate(figures, start=1):
        doc.fig(f["path"], f["caption"], i)


def _assumptions(doc: Doc, run: RunData):
    """Every parameter with its source, in the unit ``effcompare list`` shows."""
    if not (run.manifest.get("parameters_si") or {}):
        doc.h(2, "Parameters and their sources")
        doc.p("The manifest records no parameters, so their sources cannot be listed.")
        return
    parameter_tables(doc, run.manifest)


REFERENCE_STUDY = ("Novel Energy-Saving Steer-by-Wire System for Articulated Steering Vehicles: A Compact Wheel "
                   "Loader Case Study")
REFERENCE_NOTE = (f'"The paper" in the parameter sources is the reference study, "{REFERENCE_STUDY}" (named by its '
                  "title alone: the copy the project holds gives no authors or venue).")



def _sig(v, digits: int) -> str:
    """``v`` to ``digits`` significant digits, "–" where it is not a number."""
    try:
        x = float(v)
    except (TypeError, ValueError):
        return "–"
    return "–" if math.isnan(x) else f"{x:.{digits}g}"


def parameter_tables(doc: Doc, manifest: dict) -> None:
    """Every parameter of each architecture with its source, in the unit ``effcompare list``
    shows where the manifest records it; an override marked, its default beside it."""
    params = manifest.get("parameters_si") or {}
    doc.h(2, "Parameters and their sources")
    doc.p(REFERENCE_NOTE)
    for arch, entries in params.items():
        doc.h(3, arch)
        sources = [str(e.get("source", "")).lower() for e in entries.values()]
        paper = sum("paper" in x and "assumption" not in x for x in sources)
        assumed = sum("assumption" in x for x in sources)
        overridden = sum(bool(e.get("override")) for e in entries.values())
        doc.p(f"{len(entries)} parameters in all: {paper} from the paper, {assumed} assumptions, "
              f"{len(entries) - paper - assumed} from other named sources"
              + (f"; {overridden} overridden for this run (marked, the default beside)." if overridden else "."))
        rows = []
        for name, e in entries.items():
            shown = e.get("display") or {}
            value = shown.get("value", e.get("value"))
            unit = shown.get("unit", e.get("unit", ""))
            cell = _sig(value, 6) if isinstance(value, (int, float)) else str(value)
            if e.get("override"):
                d = e.get("default_display", {}).get("value")
                how = "sized" if e["override"] == "si" else f"override ({e['override']})"
                cell = f"{cell} ({how}; default {_sig(d, 6) if isinstance(d, (int, float)) else d})"
            rows.append([[("code", name)], cell, str(unit) or "–", str(e.get("source", ""))])
        doc.table(["parameter", "value", "unit", "source"], rows)


def _not_covered(doc: Doc, run: RunData, problems):
    doc.h(2, "What the numbers do not cover")
    lim = run.manifest.get("limitations")
    doc.ul([str(x) for x in lim] if lim else [DEFAULT_LIMITATION])
    bad = run.summary[run.summary["status"] != "ok"]
    doc.h(3, "Runs that did not finish ok")
    if bad.empty:
        doc.p("Every run finished ok.")
    else:
        items: list = []
        limit = 100
        for _, r in bad.head(limit).iterrows():
            v = f" (variant {r['variant']})" if run.n_variants > 1 else ""
            items.append([("code", r["architecture"]), " on ", ("code", r["cycle"]), f"{v}: ", ("b", r["status"]),
                          f" — {r['reason'] or 'no reason recorded'}"])
        if len(bad) > limit:
            items.append(f"... and {len(bad) - limit} more (see summary.csv).")
        doc.ul(items)
    missing = list(run.unrecorded)
    notes = list(run.problems) + list(problems)
    if missing:
        notes.append("No time series was recorded for " + "; ".join(f"{a} on {c}" for a, c in missing)
                     + ", so these pairs have no time-history figure.")
    if notes:
        doc.h(3, "Inputs the report could not use")
        doc.ul(notes)


def compose(run: RunData, figures: list[dict[str, Any]], problems: list[str]) -> Doc:
    doc = Doc()
    archs = ", ".join(run.architectures)
    doc.h(1, "Steering energy comparison")
    doc.p(f"{len(run.architectures)} architecture(s) ({archs}) on {len(run.cycles)} duty cycle(s) "
          f"({', '.join(run.cycles)}). This report is rebuilt from the files of the run folder alone "
          "(manifest.json, summary.csv, timeseries/); energies are integrated over each cycle.")
    _setup(doc, run)
    _results(doc, run)
    _reading(doc, run)
    _figures(doc, figures)
    _assumptions(doc, run)
    _not_covered(doc, run, problems)
    return doc


# =============================================================================== rendering
def _runs_list(runs):
    return runs if isinstance(runs, list) else [runs]


def _md_runs(runs, table=False) -> str:
    out = []
    for r in _runs_list(runs):
        if isinstance(r, tuple):
            kind, text = r
            text = str(text)
            if kind == "code":
                tick = "``" if "`" in text else "`"
                pad = " " if tick == "``" else ""
                out.append(f"{tick}{pad}{text}{pad}{tick}")
            else:
                out.append(f"**{text}**")
        else:
            out.append(str(r))
    s = "".join(out)
    if table:
        s = s.replace("\r", " ").replace("\n", " ").replace("|", "\\|")
    return s


def render_markdown(doc: Doc, run_dir: Path) -> str:
    lines: list[str] = []
    for b in doc.blocks:
        kind = b[0]
        if kind == "h":
            lines += ["#" * b[1] + " " + b[2], ""]
        elif kind == "p":
            lines += [_md_runs(b[1]), ""]
        elif kind == "ul":
            lines += [f"- {_md_runs(it)}" for it in b[1]] + [""]
        elif kind == "table":
            header, rows = b[1], b[2]
            lines.append("| " + " | ".join(_md_runs(h, True) for h in header) + " |")
            lines.append("|" + "|".join("---" for _ in header) + "|")
            for row in rows:
                lines.append("| " + " | ".join(_md_runs(c, True) for c in row) + " |")
            lines.append("")
        elif kind == "fig":
            path, caption, n = b[1], b[2], b[3]
            rel = f"figures/{path.name}"
            alt = caption.replace("[", "(").replace("]", ")").replace("\n", " ")
            lines += [f"![Figure {n}]({rel})", "", f"*Figure {n}.* {alt}", ""]
    return "\n".join(lines).rstrip() + "\n"


_CSS = """
body{font-family:-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;font-size:15px;line-height:1.45;
color:#222;max-width:1200px;margin:2em auto;padding:0 1.5em}
h1{border-bottom:2px solid #444;padding-bottom:.2em}h2{border-bottom:1px solid #bbb;margin-top:2em}
code{font-family:Menlo,Consolas,monospace;font-size:90%;background:#f3f3f3;padding:0 .25em;border-radius:3px}
.tablewrap{overflow-x:auto;margin:.8em 0}
table{border-collapse:collapse;font-size:13px}
th,td{border:1px solid #ccc;padding:.25em .5em;text-align:left;vertical-align:top}
th{background:#eee}td.num{text-align:right;font-variant-numeric:tabular-nums;white-space:nowrap}
tr.status-infeasible td{background:#fff4d6}tr.status-failed td{background:#fde2e2}
figure{margin:1.5em 0}figure img{max-width:100%;height:auto;border:1px solid #ddd}
figcaption{font-size:13px;color:#444;margin-top:.3em}
"""


def _html_runs(runs) -> str:
    out = []
    for r in _runs_list(runs):
        if isinstance(r, tuple):
            kind, text = r
            tag = "code" if kind == "code" else "strong"
            out.append(f"<{tag}>{html.escape(str(text))}</{tag}>")
        else:
            out.append(html.escape(str(r)))
    return "".join(out)


def _is_number_text(cell) -> bool:
    if not isinstance(cell, str):
        return False
    try:
        float(cell)
        return True
    except ValueError:
        return cell == "–"


def render_html(doc: Doc, title: str) -> str:
    parts = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
             f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style>", "</head>", "<body>"]
    for b in doc.blocks:
        kind = b[0]
        if kind == "h":
            parts.append(f"<h{b[1]}>{html.escape(b[2])}</h{b[1]}>")
        elif kind == "p":
            parts.append(f"<p>{_html_runs(b[1])}</p>")
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{_html_runs(it)}</li>" for it in b[1]) + "</ul>")
        elif kind == "table":
            header, rows, classes = b[1], b[2], b[3]
            t = ['<div class="tablewrap"><table>', "<thead><tr>"]
            t += [f"<th>{_html_runs(h)}</th>" for h in header]
            t.append("</tr></thead><tbody>")
            for row, cls in zip(rows, classes, strict=True):
                t.append(f'<tr class="{cls}">' if cls else "<tr>")
                for c in row:
                    td = '<td class="num">' if _is_number_text(c) else "<td>"
                    t.append(f"{td}{_html_runs(c)}</td>")
                t.append("</tr>")
            t.append("</tbody></table></div>")
            parts.append("".join(t))
        elif kind == "fig":
            path, caption, n = b[1], b[2], b[3]
            data = base64.b64encode(path.read_bytes()).decode("ascii")
            cap = html.escape(caption)
            parts.append(f'<figure><img src="data:image/png;base64,{data}" alt="Figure {n}: {cap}">'
                         f"<figcaption><strong>Figure {n}.</strong> {cap}</figcaption></figure>")
    parts += ["</body>", "</html>"]
    return "\n".join(parts) + "\n"


def atomic_write_text(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)
    return path


def build_report(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """Rebuild the figures, report.md and report.html of a run folder from its files alone.

    Returns ``{"figures": [Path, ...], "report_md": Path, "report_html": Path}``. Raises
    ``InputError`` when the folder lacks manifest.json or summary.csv or they are malformed.
    """
    return write_report(load_run(run_dir))


def write_report(run: RunData) -> dict[str, Any]:
    """Draw the figures under ``figures/`` and write report.md and report.html of a loaded run
    folder; returns what :func:`build_report` returns."""
    figures, problems = draw_all(run, run.dir / "figures")
    doc = compose(run, figures, problems)
    md = atomic_write_text(run.dir / "report.md", render_markdown(doc, run.dir))
    title = "Steering energy comparison: " + run.dir.resolve().name
    page = atomic_write_text(run.dir / "report.html", render_html(doc, title))
    return {"figures": [f["path"] for f in figures], "report_md": md, "report_html": page}
