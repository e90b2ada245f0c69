"""Figures and report of a sizing sweep (``effcompare size``), rebuilt from the run folder.

``load_sweep`` (loading.py) reads the folder's manifest.json and sweep.csv into a ``SweepData``;
``write_sweep_report`` draws the contour and Pareto figures and writes report.md and report.html
from it; ``build_sweep_report`` does both.
"""

from __future__ import annotations

import base64
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from .document import gains_lines
from .loading import SweepData, load_sweep


def _fig():
    from matplotlib.figure import Figure

    return Figure(figsize=(7.5, 5.2), dpi=110)


def _save(fig, path: Path):
    """Lay the figure out once (figures._tight_layout: no second draw, as ``bbox_inches="tight"``
    would make), write it beside ``path`` and move it into place."""
    from .figures import _tight_layout

    _tight_layout(fig)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}.png")
    fig.savefig(tmp)
    os.replace(tmp, path)
    return path


def _display(info: dict, axis: str) -> tuple[float, str]:
    """(factor, unit): an axis's sweep.csv values times the factor are in the unit of its parameter
    file (the manifest's ``sweep.axes[axis].unit``, e.g. cm^3/rev); (1, "SI") where none is given.
    sweep.csv holds SI values with displacements per revolution (``sizing.contract_si``)."""
    entry = info.get("axes", {}).get(axis)
    unit = entry.get("unit") if isinstance(entry, dict) else None
    if not unit:
        return 1.0, "SI"
    from ..units import _si_magnitude

    try:
        factor = 1.0 / _si_magnitude(unit)
    except Exception:  # a unit this pint cannot read: the SI values as they are
        return 1.0, "SI"
    if "/rev" in unit.replace(" ", ""):
        factor /= 2.0 * math.pi
    return factor, unit


def pareto_front(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Indices of the points not dominated in (x, y), both minimised."""
    order = np.lexsort((y, x))
    front, best = [], np.inf
    for i in order:
        if y[i] < best:
            front.append(i)
            best = y[i]
    return np.array(front, dtype=int)


def build_sweep_report(run_dir: str | os.PathLike[str]) -> dict[str, Any]:
    """The figures, report.md and report.html of a sizing folder, from its files alone."""
    return write_sweep_report(load_sweep(run_dir))


def write_sweep_report(sd: SweepData) -> dict[str, Any]:
    """The figures under ``figures/``, report.md and report.html of a loaded sizing folder."""
    run_dir, man, sweep = sd.dir, sd.manifest, sd.sweep
    info = man["sweep"]
    axes = list(info["axes"])
    figs = []
    ok = sweep.status == "ok"
    # feasible region and contours over the first two axes
    if len(axes) >= 2:
        a, b = axes[0], axes[1]
        rest = axes[2:]
        sub = sweep
        if rest:  # other axes fixed at the recommended design's values
            rec = info.get("recommended") or {}
            for k in rest:
                v = (rec.get("parameters_si") or {}).get(k, sweep[k].iloc[0])
                v = sweep[k].iloc[(sweep[k] - v).abs().argmin()]
                sub = sub[sub[k] == v]
        xs, ys = np.unique(sub[a]), np.unique(sub[b])
        (fa, ua), (fb, ub) = _display(info, a), _display(info, b)
        if len(xs) > 1 and len(ys) > 1:
            for col, label in (("shaft_energy_J", "shaft energy [kJ]"), ("fuel_g", "fuel due to steering [g]")):
                fig = _fig()
                ax = fig.add_subplot()
                piv = sub.pivot_table(index=b, columns=a, values=col)
                feas = sub.assign(f=(sub.status == "ok").astype(float)).pivot_table(index=b, columns=a, values="f")
                scale = 1e-3 if col.endswith("_J") else 1.0
                cs = ax.contourf(piv.columns * fa, piv.index * fb, piv.values * scale, levels=12, cmap="viridis")
                fig.colorbar(cs, ax=ax, label=label)
                if 0 < np.nanmin(feas.values) or np.nanmax(feas.values) > 0:
                    try:
                        ax.contour(feas.columns * fa, feas.index * fb, feas.values, levels=[0.5], colors="red",
                                   linewidths=2)
                    except Exception:
                        pass
                m = sub.status != "ok"
                ax.scatter(sub[a][m] * fa, sub[b][m] * fb, marker="x", color="red", s=18, label="infeasible / failed")
                ax.scatter(sub[a][~m] * fa, sub[b][~m] * fb, marker="o", facecolor="none", edgecolor="white", s=18,
                           label="ok")
                rec = info.get("recommended")
                if rec:
                    ax.scatter([rec["parameters_si"][a] * fa], [rec["parameters_si"][b] * fb], marker="*", s=200,
                               color="gold",
                               edgecolor="black", label="recommended", zorder=5)
                ax.set_xlabel(f"{a} [{ua}]")
                ax.set_ylabel(f"{b} [{ub}]")
                ax.set_title(f"{label} over the grid; red line: feasibility boundary")
                ax.legend(loc="best", fontsize=8)
                figs.append(_save(fig, run_dir / "figures" / f"sweep_{col}.png"))
    # Pareto front: energy against tracking error
    fig = _fig()
    ax = fig.add_subplot()
    x = sweep.tracking_max_deg.to_numpy()
    y = sweep.shaft_energy_J.to_numpy() * 1e-3
    good = np.isfinite(x) & np.isfinite(y)
    ax.scatter(x[good & ~ok], y[good & ~ok], color="0.6", s=14, label="infeasible")
    ax.scatter(x[good & ok], y[good & ok], color="tab:blue", s=14, label="ok")
    idx = np.nonzero(good)[0]
    if idx.size:
        front = idx[pareto_front(x[idx], y[idx])]
        ax.plot(x[front], y[front], "-o", color="tab:orange", ms=4, label="Pareto front")
    ax.axvline(info["thresholds"].get("requirement.tracking_max", {}).get("value", np.nan), color="red", ls="--",
               label="tracking requirement")
    ax.set_xlabel("largest tracking error [deg]")
    ax.set_ylabel("shaft energy [kJ]")
    ax.legend(fontsize=8)
    ax.set_title("Energy against tracking error, every variant")
    figs.append(_save(fig, run_dir / "figures" / "sweep_pareto.png"))

    rec = info.get("recommended")
    lines = ["# Sizing sweep", ""]
    gains = gains_lines(man)
    if gains:
        lines += ["Controllers (every variant): " + " / ".join(gains), ""]
    if rec:
        lines += [
            "## Recommended design",
            "",
            "Least fuel among the feasible variants: "
            + ", ".join(f"`{k}` = {v}" for k, v in rec["parameters"].items())
            + f"; fuel {rec['row']['fuel_g']:.3f} g, shaft energy {rec['row']['shaft_energy_J'] / 1e3:.2f} kJ, "
            f"margin to the nearest limit {rec['margin']:.1%}"
            + (f" (limit `{rec['limit']}`: {rec['margin_against']})" if rec.get("limit") else "") + ".",
            "",
            "The margin is the smallest relative slack over the architecture's limits listed below "
            "(threshold minus value for an upper limit, value minus threshold for a lower one, over the "
            "threshold's magnitude; over the engine's largest full-load torque for the engine's torque): how far "
            "the design is from the first limit it would break, not how good it is.",
            "",
        ]
        for edge in rec.get("edges") or []:
            lines += [f"**Edge of the grid:** {edge['text']}.", ""]
        if info.get("refined"):
            r = info["refined"]
            lines += ["Gradient-refined optimum: " + ", ".join(f"`{k}` = {v}" for k, v in r["parameters"].items())
                      + f"; objective {r['objective']:.4g} (grid best {r['grid_objective']:.4g}); constraints "
                      + ("met" if r["feasible"] else "NOT met") + ".", ""]
    else:
        lines += ["## No feasible design", "", "Every variant missed a requirement; see the table.", ""]
    lines += [
        f"Variants: {info['variants']} ({', '.join(f'{k}: {v}' for k, v in sweep.status.value_counts().items())}); "
        f"energy basis: {info['energy_basis']}; wall time {info['wall_time_s']:.1f} s on {info['scheduler']}.",
        "",
        "## Feasibility limits",
        "",
    ]
    if info.get("limits"):
        lines += [f"- `{lim['name']}`: {lim['text']}" for lim in info["limits"]]
    else:
        lines += [f"- `{k}` = {v['value']:g} {v['unit']}" for k, v in info["thresholds"].items()]
    lines.append("")
    if "limit" in sweep:
        binding = sweep[sweep.status != "failed"].groupby("limit").size()
        if len(binding):
            lines += ["Limit with the smallest margin, variants: "
                      + ", ".join(f"`{k}` {v}" for k, v in binding.items() if k == k and k) + ".", ""]
    bounds = info.get("axis_bounds") or []
    for axis in dict.fromkeys(b["axis"] for b in bounds):
        rows = [b for b in bounds if b["axis"] == axis]
        lines += [
            f"## {rows[0]['bound'].capitalize()} `{axis}` that keeps {', '.join(f'`{x}`' for x in rows[0]['limits'])}",
            "",
        ]
        for b in rows:
            fixed = ", ".join(f"{k} = {x:g}" for k, x in b["fixed"].items()) or "all variants"
            lines.append(f"- {fixed}: " + (b["value"] if b["value"] is not None else "none in the grid"))
        lines.append("")
    lines += ["## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in figs] + [""]
    lines += [
        "## Variants",
        "",
        sweep.head(200).to_markdown(index=False)
        if hasattr(sweep, "to_markdown") and _has_tabulate()
        else "See sweep.csv.",
        "",
    ]
    md = "\n".join(lines)
    (run_dir / "report.md").write_text(md, encoding="utf-8")
    html = [
        "<html><head><meta charset='utf-8'><title>Sizing "
        "sweep</title><style>body{font-family:sans-serif;max-width:60em;margin:auto}</style></head><body>"
    ]
    for line in lines:
        if line.startswith("!["):
            name = line.split("(figures/")[1].rstrip(")")
            data = base64.b64encode((run_dir / "figures" / name).read_bytes()).decode()
            html.append(f"<p><img alt='{name}' src='data:image/png;base64,{data}' style='max-width:100%'></p>")
        elif line.startswith("# "):
            html.append(f"<h1>{line[2:]}</h1>")
        elif line.startswith("## "):
            html.append(f"<h2>{line[3:]}</h2>")
        elif line.strip():
            html.append(f"<p>{line}</p>")
    html.append("</body></html>")
    (run_dir / "report.html").write_text("\n".join(html), encoding="utf-8")
    return {"figures": figs, "report_md": run_dir / "report.md", "report_html": run_dir / "report.html"}


def _has_tabulate():
    try:
        import tabulate  # noqa: F401

        return True
    except ImportError:
        return False
