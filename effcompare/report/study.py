"""The working-day study's report, rebuilt from the files of its folder alone.

``load_study(dir)`` (loading.py) reads study.csv, sensitivity.csv, summary.csv, mix.csv,
standby.csv and manifest.json into a ``StudyData``; ``compose_study`` turns them into a document
whose first screen answers the question (each architecture's saving of the machine's fuel
against the baseline per working hour, with its band and the three assumptions that move it
most), then the sized designs and their margins, the per-cycle breakdown, where the energy goes,
the standby draw and the parameters with their sources; ``write_study_report`` draws the tornado
chart and writes report.md and report.html (document.py renders them), ``build_study_report``
loads a folder and writes its report. It does not import the simulation.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import pandas as pd

from ..energy import CATEGORIES
from .document import Doc, atomic_write_text, fmt, parameter_tables, render_html, render_markdown
from .loading import StudyData, load_study

__all__ = ["StudyData", "build_study_report", "compose_study", "load_study", "tornado_figure", "write_study_report"]


def _num(v) -> float:
    try:
        x = float(v)
    except (TypeError, ValueError):
        return math.nan
    return x


def _g(v, digits: int = 4) -> str:
    x = _num(v)
    return "–" if math.isnan(x) else f"{x:.{digits}g}"


def _text(v) -> str:
    return "" if v is None or (isinstance(v, float) and math.isnan(v)) else str(v)


def _top(sd: StudyData, arch: str, n: int = 3) -> pd.DataFrame:
    s = sd.sensitivity[sd.sensitivity.architecture == arch].copy()
    s["_swing"] = (s.saving_at_high_pct.map(_num) - s.saving_at_low_pct.map(_num)).abs()
    return s.sort_values("_swing", ascending=False, kind="stable").head(n)


def tornado_figure(sd: StudyData, arch: str, out_dir: Path, n: int = 10) -> Path | None:
    """Saving at each uncertain parameter's range ends (bars from the nominal), largest swing on top."""
    from .figures import _new_figure, _save, _tight_layout, safe_name

    s = _top(sd, arch, n)
    if s.empty:
        return None
    row = sd.table.set_index("architecture").loc[arch]
    nominal = _num(row["machine_fuel_saving_pct"])
    fig = _new_figure(7.0, 0.45 * len(s) + 1.4)
    ax = fig.add_subplot(111)
    labels = []
    for i, (_, r) in enumerate(s.iloc[::-1].iterrows()):
        lo, hi = _num(r.saving_at_low_pct), _num(r.saving_at_high_pct)
        ax.barh(i, lo - nominal, left=nominal, color="#1f77b4", height=0.6)
        ax.barh(i, hi - nominal, left=nominal, color="#d62728", height=0.6)
        labels.append(f"{r.parameter} ({_g(r.low, 3)}..{_g(r.high, 3)} {r.unit})")
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels(labels)
    ax.axvline(nominal, color="k", lw=0.8)
    ax.set_xlabel(f"machine fuel saving against {sd.manifest.get('study', {}).get('baseline', 'the baseline')} [%]")
    ax.set_title(f"{arch}: blue = range low, red = range high, line = nominal {nominal:.2f} %", loc="right")
    _tight_layout(fig)
    return _save(fig, out_dir / f"tornado_{safe_name(arch)}.png")


def compose_study(sd: StudyData, figures: list[tuple[Path, str]]) -> Doc:
    doc = Doc()
    st = sd.manifest.get("study", {})
    base = st.get("baseline", "")
    weights = st.get("weights", {})
    mix = ", ".join(f"{c} {100 * w:.0f} %" for c, w in weights.items())
    doc.h(1, f"Working-day study: the machine's fuel against {base}")
    doc.p(f"Each architecture sized for this machine on the working cycles ({mix} of a working hour), then compared "
          f"with {base} at its own sized design. Saving = the whole machine's fuel per working hour (base load of "
          f"the cycles plus steering), positive = saves; the band is the 5-95 % range over "
          f"{st.get('samples', 0)} joint samples of the uncertain assumptions (seed {st.get('seed')}).")
    rows = []
    for _, r in sd.table.iterrows():
        if r.architecture == base:
            continue
        top = _top(sd, r.architecture)
        movers = "; ".join(
            f"{t.parameter} ({fmt(_num(t.saving_at_low_pct), 2)} to {fmt(_num(t.saving_at_high_pct), 2)} %)"
            for _, t in top.iterrows()
        )
        rows.append([[("code", r.architecture)], str(r.status), fmt(_num(r.machine_fuel_saving_L_per_h), 3),
                     fmt(_num(r.machine_fuel_saving_pct), 2),
                     f"{fmt(_num(r.saving_p05_pct), 2)} .. {fmt(_num(r.saving_p95_pct), 2)}", movers or "–"])
        verdict = "saves" if _num(r.machine_fuel_saving_pct) > 0 else "costs"
        doc.p(("b", r.architecture), f" {verdict} {abs(_num(r.machine_fuel_saving_L_per_h)):.3f} L of fuel per "
               f"working hour ({_num(r.machine_fuel_saving_pct):+.2f} % of the machine's fuel; 5-95 %: "
               f"{_num(r.saving_p05_pct):+.2f} to {_num(r.saving_p95_pct):+.2f} %) against {base}. "
               f"It moves most with: {movers or 'no uncertain parameter'}."
               + (f" The band is over the {_num(r.get('samples_ok')):.0f} samples at which it and {base} are both "
                  f"feasible ({_num(r.get('samples_infeasible')):.0f} of {_num(r.get('samples')):.0f} infeasible)."
                  if math.isfinite(_num(r.get("samples_infeasible"))) else "")
               + (f" Status {r.status}: {_text(r.reason)}" if r.status != "ok" else ""))
    doc.table(["architecture", "status", "saving [L/h]", "saving [%]", "band 5-95 % [%]",
               "the three assumptions that move it most (saving at the range's low and high end)"], rows)
    for path, caption in figures:
        doc.fig(path, caption, len([b for b in doc.blocks if b[0] == "fig"]) + 1)

    doc.h(2, "Sized designs and their margins")
    doc.p("Each architecture's sizing axes swept on every cycle; the sized design is the feasible variant of least "
          "steering fuel per working hour (sizing/ARCH/sweep.csv holds every variant). The margin is the smallest "
          "normalised slack over the architecture's limits (> 0: feasible), against the limit named.")
    doc.table(["architecture", "design", "status", "margin", "limit", "machine [L/h]", "steering [L/h]",
               "shaft [kWh/h]", "reason"],
              [[[("code", r.architecture)], _text(r.design), str(r.status), fmt(_num(r.margin), 3), _text(r.limit),
                fmt(_num(r.machine_fuel_L_per_h), 3), fmt(_num(r.steering_fuel_L_per_h), 3),
                fmt(_num(r.shaft_energy_J_per_h) / 3.6e6, 3), _text(r.reason) or "–"] for _, r in sd.table.iterrows()])

    doc.h(2, "Per cycle")
    doc.table(["architecture", "cycle", "status", "machine [L/h]", "steering [L/h]", "shaft [kJ]", "actuator [kJ]",
               "margin", "limit"],
              [[[("code", r.architecture)], str(r.cycle), str(r.status), fmt(_num(r.machine_fuel_L_per_h), 3),
                fmt(_num(r.fuel_L_per_h), 3), fmt(_num(r.shaft_energy_J) / 1e3, 2),
                fmt(_num(r.actuator_work_J) / 1e3, 2), fmt(_num(r.margin), 3), _text(r.limit)]
               for _, r in sd.summary.iterrows()])

    doc.h(2, "Where the energy goes")
    doc.p("Per working hour of the mix at each sized design: the shaft energy splits into actuator work, each named "
          "loss and stored energy (kWh per hour; the share of the shaft energy in brackets).")
    cats = [c for c in CATEGORIES if f"loss_{c}_J" in sd.mix.columns]
    rows = []
    for _, r in sd.mix.iterrows():
        shaft = _num(r.shaft_energy_J)
        cell = [[("code", r.architecture)], fmt(shaft / 3.6e6, 3)]
        for k in ["actuator_work_J", *[f"loss_{c}_J" for c in cats], "stored_energy_change_J"]:
            v = _num(r[k])
            cell.append(f"{v / 3.6e6:.3f} ({100 * v / shaft:.0f} %)" if shaft else "–")
        rows.append(cell)
    doc.table(["architecture", "shaft", "actuator", *cats, "stored"], rows)

    doc.h(2, "Standby draw")
    doc.p(f"At standstill with no steering command, at {st.get('standby_engine_speed_rpm', 1500):g} rpm, in the sized "
          "design's steady standby state: what the system takes from the shaft while the loader does not steer.")
    doc.table(["architecture", "shaft [W]", *[c for c in CATEGORIES if f"loss_{c}_W" in sd.standby.columns]],
              [[[("code", r.architecture)], fmt(_num(r.shaft_power_W), 1),
                *[fmt(_num(r[f"loss_{c}_W"]), 1) for c in CATEGORIES if f"loss_{c}_W" in sd.standby.columns]]
               for _, r in sd.standby.iterrows()])

    doc.h(2, "Uncertain parameters and the saving's sensitivity")
    doc.p("Every parameter with a range in its parameter file, in the unit effcompare list shows. Elasticity = "
          "d(saving)/d(parameter) x parameter / saving; the saving at the range's ends is simulated with that "
          "parameter alone moved. A path that two architectures share takes the same value in both.")
    doc.table(["architecture", "parameter", "value", "range", "unit", "elasticity", "saving at low [%]",
               "saving at high [%]", "method", "why this range"],
              [[[("code", r.architecture)], [("code", r.parameter)], _g(r.value),
                f"{_g(r.low)} .. {_g(r.high)}", str(r.unit), fmt(_num(r.elasticity), 3),
                fmt(_num(r.saving_at_low_pct), 2), fmt(_num(r.saving_at_high_pct), 2), str(r.method),
                _text(r.range_source)] for _, r in sd.sensitivity.iterrows()])
    parameter_tables(doc, sd.manifest)
    doc.h(2, "What the numbers do not cover")
    doc.ul([str(x) for x in sd.manifest.get("limitations", [])])
    return doc


def build_study_report(run_dir: str | os.PathLike[str]) -> dict:
    """The tornado charts, report.md and report.html of a study folder, from its files alone."""
    return write_study_report(load_study(run_dir))


def write_study_report(sd: StudyData) -> dict:
    """The tornado charts under ``figures/``, report.md and report.html of a loaded study folder."""
    out = sd.dir / "figures"
    figures = []
    base = sd.manifest.get("study", {}).get("baseline", "")
    for arch in sd.table.architecture:
        if arch == base:
            continue
        p = tornado_figure(sd, arch, out)
        if p is not None:
            figures.append((p, f"{arch}: the saving against {base} with each uncertain parameter at the low (blue) "
                               "and high (red) end of its range, the others at their values."))
    doc = compose_study(sd, figures)
    md = atomic_write_text(sd.dir / "report.md", render_markdown(doc, sd.dir))
    page = atomic_write_text(sd.dir / "report.html", render_html(doc, "Working-day study: " + sd.dir.resolve().name))
    return {"figures": [p for p, _ in figures], "report_md": md, "report_html": page}
