"""Figures of a run folder, drawn from its files alone (numpy, pandas, matplotlib/Agg).

Every function takes the loaded run (``loading.RunData``: ``summary`` frame, ``manifest``
dict, ``timeseries(arch, cycle)`` lookup, ``architectures`` and ``cycles`` in order) and
writes one PNG atomically, returning ``(path, caption)``. Nothing here knows the simulation:
columns are used only when a file has them.
"""

from __future__ import annotations

import io
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import matplotlib
import matplotlib.transforms

matplotlib.use("Agg")

import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

DPI = 110

from ..energy import CATEGORIES  # noqa: E402  (pure constants: no simulation import)

if TYPE_CHECKING:
    import pandas as pd

# one row of summary.csv as a dict (column -> value)
Row = dict[str, Any]


class RunFiles(Protocol):
    """What the figures read of a run folder: report.loading.RunData."""

    architectures: list[str]
    cycles: list[str]
    manifest: dict
    rows0: dict[tuple[str, str], Row]

    def timeseries(self, arch: str, cycle: str) -> pd.DataFrame | None: ...

CATEGORY_LABELS = {
    "pump_volumetric": "pump volumetric",
    "pump_torque": "pump torque",
    "throttling": "throttling",
    "relief": "relief",
    "charge": "charge",
    "line": "lines",
    "friction": "actuator friction",
    "electric": "electric",
    "mechanical": "mechanical",
}
_CATEGORY_COLORS = (
    "#1f77b4",
    "#aec7e8",
    "#d62728",
    "#ff7f0e",
    "#9467bd",
    "#8c564b",
    "#e377c2",
    "#bcbd22",
    "#17becf",
)
CATEGORY_COLORS = dict(zip(CATEGORIES, _CATEGORY_COLORS, strict=True))
_ARCH_COLORS = (
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf",
)

_RC: dict = {
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "axes.spines.top": False,
    "axes.spines.right": False,
}

# Plotting more points than pixels only slows the PNG down.
_MAX_POINTS = 4000


def safe_name(text: str) -> str:
    """A file-name-safe version of an architecture or cycle name (:func:`effcompare.names.file_name`)."""
    from ..names import file_name

    return file_name(text)


def arch_color(run: RunFiles, arch: str) -> str:
    archs = list(run.architectures)
    i = archs.index(arch) if arch in archs else len(archs)
    return _ARCH_COLORS[i % len(_ARCH_COLORS)]


def _new_figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def _tight_layout(fig: Figure) -> None:
    """Lay the figure out once (matplotlib's tight layout), then leave it without a layout engine.

    ``Figure.tight_layout`` leaves a placeholder engine behind, and ``savefig`` draws a figure
    that has an engine once more before rendering it (to lay it out again): a whole extra pass
    over every text for a layout that is already done. Without the engine the saved PNG is the
    same, pixel for pixel, at about a third less drawing."""
    fig.tight_layout()
    fig.set_layout_engine(None)


def _save(fig: Figure, path: Path) -> Path:
    """Render to memory, then write a temp file beside ``path`` and move it into place."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(buf.getvalue())
    os.replace(tmp, path)
    return path


def _thin(frame):
    n = len(frame)
    if n <= _MAX_POINTS:
        return frame
    step = int(math.ceil(n / _MAX_POINTS))
    return frame.iloc[::step]


def _num(value) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return float("nan")
    return v


def _status_note(row) -> str:
    status = str(row.get("status", ""))
    return "" if status == "ok" else f" [{status.upper()}]"


def _cycle_info(run, cycle: str) -> dict:
    info = run.manifest.get("cycles", {}).get(cycle)
    return info if isinstance(info, dict) else {}


def _range_text(rng, unit: str) -> str:
    try:
        lo, hi = float(rng[0]), float(rng[1])
    except (TypeError, ValueError, IndexError, KeyError):
        return ""
    if math.isclose(lo, hi, rel_tol=1e-9, abs_tol=1e-9):
        return f"{lo:g} {unit}"
    return f"{lo:g} to {hi:g} {unit}"


# ------------------------------------------------------------------ per (architecture, cycle)
def _panels(frame, three_dof: bool):
    """(y label, [(column, label, scale, style)]) for each panel whose columns are present."""
    cols = set(frame.columns)
    specs = [
        (
            "Articulation angle [deg]",
            [("articulation_cmd_deg", "command", 1.0, dict(color="k", ls="--", lw=1.0)),
             ("articulation_deg", "actual", 1.0, dict(color="#1f77b4", lw=1.4))],
        ),
        (
            "Chamber pressure [bar]",
            [("p_A_bar", "$p_A$", 1.0, dict(color="#d62728", lw=1.2)),
             ("p_B_bar", "$p_B$", 1.0, dict(color="#1f77b4", lw=1.2)),
             ("p_LP_bar", "$p_{LP}$ (low-pressure side)", 1.0, dict(color="#2ca02c", lw=1.0, ls=":"))],
        ),
        ("Actuator force [kN]", [("actuator_force_N", "actuator force", 1e-3, dict(color="#9467bd", lw=1.2))]),
    ]
    if three_dof:
        specs += [
            (
                "Tire slip angle [deg]",
                [("slip_front_deg", "front axle", 1.0, dict(color="#ff7f0e", lw=1.2)),
                 ("slip_rear_deg", "rear axle", 1.0, dict(color="#8c564b", lw=1.2, ls="--"))],
            ),
            (
                "Tire lateral force [kN]",
                [("tire_force_front_N", "front axle", 1e-3, dict(color="#ff7f0e", lw=1.2)),
                 ("tire_force_rear_N", "rear axle", 1e-3, dict(color="#8c564b", lw=1.2, ls="--"))],
            ),
        ]
    specs += [
        ("Motor current [A]", [("motor_current_A", "motor current", 1.0, dict(color="#17becf", lw=1.2))]),
        ("Electric bus power [kW]", [("bus_power_W", "bus power", 1e-3, dict(color="#bcbd22", lw=1.2))]),
    ]
    out = []
    for ylabel, lines in specs:
        present = [ln for ln in lines if ln[0] in cols]
        if present:
            out.append((ylabel, present))
    return out


def timeseries_figure(run: RunFiles, row: Row, frame: pd.DataFrame, out_dir: Path) -> tuple[Path, str]:
    """Multi-panel time history of one architecture on one cycle (angle, pressures, force, tires)."""
    arch, cycle = str(row["architecture"]), str(row["cycle"])
    info = _cycle_info(run, cycle)
    slip_cols = {"slip_front_deg", "slip_rear_deg", "tire_force_front_N", "tire_force_rear_N"}
    three_dof = info.get("mechanics") == "three_dof" or bool(slip_cols & set(frame.columns))
    frame = _thin(frame)
    t = frame["time_s"].to_numpy(dtype=float)
    panels = _panels(frame, three_dof)
    with matplotlib.rc_context(_RC):
        fig = _new_figure(8.0, 1.9 * max(len(panels), 1) + 0.9)
        axes = fig.subplots(max(len(panels), 1), 1, sharex=True, squeeze=False)[:, 0]
        for ax, (ylabel, lines) in zip(axes, panels, strict=False):
            for col, label, scale, style in lines:
                ax.plot(t, frame[col].to_numpy(dtype=float) * scale, label=label, **style)
            ax.set_ylabel(ylabel)
            ax.legend(loc="best", frameon=False, ncol=len(lines))
        axes[-1].set_xlabel("Time [s]")
        speed = _range_text(info.get("speed_kmh"), "km/h")
        mech = info.get("mechanics", "")
        sub = ", ".join(x for x in (mech and f"{mech} mechanics", speed and f"speed {speed}") if x)
        fig.suptitle(f"{arch} on {cycle}{_status_note(row)}" + (f"\n({sub})" if sub else ""), fontsize=11)
        _tight_layout(fig)
        path = _save(fig, out_dir / f"timeseries__{safe_name(arch)}__{safe_name(cycle)}.png")
    names = [ylabel.split(" [")[0].lower() for ylabel, _ in panels]
    caption = f"{arch} on {cycle}: time histories of " + ", ".join(names) + "."
    if str(row.get("status")) != "ok":
        caption += f" The run is {row.get('status')}: {row.get('reason') or 'no reason recorded'}."
    return path, caption


# ------------------------------------------------------------------ comparisons
def energy_bars_figure(run: RunFiles, rows: dict[tuple[str, str], Row], out_dir: Path) -> tuple[Path, str]:
    """Stacked loss bars (kJ) per cycle, architectures side by side, with work/stored markers."""
    archs, cycles = list(run.architectures), list(run.cycles)
    used = [c for c in CATEGORIES if any(abs(_num(r.get(f"loss_{c}_J"))) > 0 for r in rows.values())]
    n_a = len(archs)
    gap = 0.8
    positions, labels, group_centers = {}, [], []
    x = 0.0
    for cycle in cycles:
        start = x
        for arch in archs:
            if (arch, cycle) in rows:
                positions[(arch, cycle)] = x
                labels.append((x, arch))
                x += 1.0
        if x > start:
            group_centers.append(((start + x - 1.0) / 2.0, cycle, start, x - 1.0))
            x += gap
    n_bars = max(len(positions), 1)
    width_in = min(max(6.5, 0.75 * n_bars + 3.0), 28.0)
    with matplotlib.rc_context(_RC):
        fig = _new_figure(width_in, 5.2)
        ax = fig.add_subplot(1, 1, 1)
        for (arch, cycle), xpos in positions.items():
            r = rows[(arch, cycle)]
            ok = str(r.get("status")) == "ok"
            pos_base, neg_base = 0.0, 0.0
            any_value = False
            for c in used:
                v = _num(r.get(f"loss_{c}_J")) / 1e3
                if not math.isfinite(v) or v == 0:
                    continue
                any_value = True
                base = pos_base if v > 0 else neg_base
                ax.bar(xpos, v, 0.72, bottom=base, color=CATEGORY_COLORS[c], edgecolor="white", lw=0.5,
                       hatch=None if ok else "//", alpha=1.0 if ok else 0.55)
                if v > 0:
                    pos_base += v
                else:
                    neg_base += v
            work = _num(r.get("actuator_work_J")) / 1e3
            stored = _num(r.get("stored_energy_change_J")) / 1e3
            shaft = _num(r.get("shaft_energy_J")) / 1e3
            if math.isfinite(shaft):
                ax.plot([xpos - 0.36, xpos + 0.36], [shaft, shaft], color="k", lw=2.0)
            if math.isfinite(work):
                ax.plot(xpos, work, marker="D", color="k", ms=6, ls="none")
            if math.isfinite(stored):
                ax.plot(xpos, stored, marker="o", mfc="white", mec="k", ms=6, ls="none")
            no_data = not any_value and not math.isfinite(shaft)
            if not ok or no_data:
                top = max(pos_base, shaft if math.isfinite(shaft) else 0.0, 0.0)
                label = "" if ok else str(r.get("status")).upper()
                label += "\n(no energy data)" if no_data else ""
                ax.annotate(label.strip(), (xpos, top), xytext=(0, 4), textcoords="offset points",
                            ha="center", va="bottom", fontsize=8, color="#b00000", fontweight="bold")
        ax.set_xticks([p for p, _ in labels], [a for _, a in labels], rotation=30 if n_a > 1 else 0,
                      ha="right" if n_a > 1 else "center")
        last = max(positions.values()) if positions else 0.0
        ax.set_xlim(-0.7, last + 0.7)
        trans = matplotlib.transforms.blended_transform_factory(ax.transData, ax.transAxes)
        for k, (center, name, first_bar, _) in enumerate(group_centers):
            ax.text(center, 1.01, f"cycle: {name}", transform=trans, ha="center", va="bottom", fontweight="bold")
            if k:
                ax.axvline((group_centers[k - 1][3] + first_bar) / 2.0, color="#999999", lw=0.8, ls="-")
        ax.grid(axis="x", visible=False)
        ax.axhline(0, color="k", lw=0.6)
        ax.set_ylabel("Energy over the cycle [kJ]")
        fig.suptitle("Energy per loss category, architectures side by side on each cycle", fontsize=11)
        handles: list = [Patch(color=CATEGORY_COLORS[c], label=CATEGORY_LABELS[c]) for c in used]
        handles += [
            Line2D([], [], color="k", lw=2.0, label="shaft energy"),
            Line2D([], [], marker="D", color="k", ls="none", label="actuator work"),
            Line2D([], [], marker="o", mfc="white", mec="k", ls="none", label="stored-energy change"),
        ]
        if any(str(r.get("status")) != "ok" for r in rows.values()):
            handles.append(Patch(facecolor="#cccccc", hatch="//", edgecolor="white", label="run not ok (see tables)"))
        ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), frameon=False)
        _tight_layout(fig)
        path = _save(fig, out_dir / "energy_by_loss.png")
    caption = (
        "Energy lost in each category over each cycle (stacked bars, kJ), architectures side by side. "
        "The black bar marks the shaft energy, the diamond the actuator work and the open circle the change "
        "of stored energy; bars plus diamond plus circle add up to the shaft energy up to the balance residual."
    )
    if any(str(r.get("status")) != "ok" for r in rows.values()):
        caption += (" Hatched bars are runs that are not ok (infeasible or failed); their numbers are shown "
                    "but not compared.")
    return path, caption


def loss_flow_figure(
    run: RunFiles, cycle: str, rows: dict[tuple[str, str], Row], out_dir: Path
) -> tuple[Path, str]:
    """Horizontal waterfall per architecture: shaft energy, minus each loss, leaving work + stored."""
    archs = [a for a in run.architectures if (a, cycle) in rows]
    with matplotlib.rc_context(_RC):
        fig = _new_figure(8.5, 1.0 + 2.3 * len(archs))
        axes = fig.subplots(len(archs), 1, squeeze=False)[:, 0]
        for ax, arch in zip(axes, archs, strict=True):
            r = rows[(arch, cycle)]
            shaft = _num(r.get("shaft_energy_J")) / 1e3
            title = f"{arch}{_status_note(r)}"
            ax.set_title(title, loc="left", color="k" if str(r.get("status")) == "ok" else "#b00000")
            if not math.isfinite(shaft):
                ax.text(0.5, 0.5, f"no energy figures: {r.get('reason') or r.get('status')}", transform=ax.transAxes,
                        ha="center", va="center")
                ax.set_yticks([])
                continue
            steps = []
            for c in CATEGORIES:
                v = _num(r.get(f"loss_{c}_J")) / 1e3
                if math.isfinite(v) and abs(v) > 1e-9 * max(abs(shaft), 1e-12):
                    steps.append((CATEGORY_LABELS[c], -v, CATEGORY_COLORS[c]))
            stored = _num(r.get("stored_energy_change_J")) / 1e3
            if math.isfinite(stored) and stored != 0:
                steps.append(("stored-energy change", -stored, "#7f7f7f"))
            resid = _num(r.get("balance_residual_J")) / 1e3
            if math.isfinite(resid) and abs(resid) > 1e-4 * max(abs(shaft), 1e-12):
                steps.append(("balance residual", -resid, "#000000"))
            work = _num(r.get("actuator_work_J")) / 1e3
            names = ["shaft energy"]
            lefts, widths, colors = [0.0], [shaft], ["#4d4d4d"]
            level = shaft
            for name, delta, color in steps:
                names.append(f"- {name}")
                lefts.append(min(level, level + delta))
                widths.append(abs(delta))
                colors.append(color)
                level += delta
            names.append("actuator work")
            lefts.append(min(0.0, work) if math.isfinite(work) else 0.0)
            widths.append(abs(work) if math.isfinite(work) else 0.0)
            colors.append("#2ca02c")
            y = np.arange(len(names))[::-1]
            ax.barh(y, widths, left=lefts, color=colors, height=0.65)
            # connectors: the running level after each step
            level = shaft
            for i, (_, delta, _) in enumerate(steps):
                ax.plot([level, level], [y[i] - 0.33, y[i + 1] + 0.33], color="#888888", lw=0.7, ls=":")
                level += delta
            if steps:
                ax.plot([level, level], [y[len(steps)] - 0.33, y[-1] + 0.33], color="#888888", lw=0.7, ls=":")
            denom = abs(shaft) if shaft else float("nan")
            values = [shaft] + [-d for _, d, _ in steps] + [work]
            for yi, left, w, v in zip(y, lefts, widths, values, strict=True):
                share = f" ({100 * v / denom:.1f} %)" if math.isfinite(denom) and math.isfinite(v) else ""
                ax.text(left + w, yi, f"  {v:.3g} kJ{share}", va="center", ha="left", fontsize=8)
            ax.set_yticks(y, names)
            xmax = max([abs(shaft)] + [left + w for left, w in zip(lefts, widths, strict=True)])
            xmin = min([0.0] + lefts)
            ax.set_xlim(xmin - 0.02 * xmax, xmin + 1.35 * (xmax - xmin) if xmax > xmin else 1.0)
            ax.axvline(0, color="k", lw=0.6)
            ax.grid(axis="y", visible=False)
        axes[-1].set_xlabel("Energy over the cycle [kJ]")
        fig.suptitle(f"Where the shaft energy goes on {cycle}", fontsize=11)
        _tight_layout(fig)
        path = _save(fig, out_dir / f"loss_flow__{safe_name(cycle)}.png")
    caption = (
        f"Energy flow on {cycle}, one waterfall per architecture: the shaft energy, less each loss category "
        "(and the change of stored energy), leaves the actuator work; percentages are shares of the shaft energy."
    )
    return path, caption


def overlay_figure(
    run: RunFiles,
    cycle: str,
    rows: dict[tuple[str, str], Row],
    frames: dict[tuple[str, str], pd.DataFrame],
    out_dir: Path,
) -> tuple[Path, str]:
    """Shaft power and chamber pressures of every architecture over time on one cycle."""
    archs = [a for a in run.architectures if (a, cycle) in frames]
    has_p = [a for a in archs if {"p_A_bar", "p_B_bar"} & set(frames[(a, cycle)].columns)]
    n = 2 + (1 if has_p else 0)
    with matplotlib.rc_context(_RC):
        fig = _new_figure(8.5, 2.3 * n + 0.9)
        axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
        for arch in archs:  # the command once, from the first series that has it
            f = frames[(arch, cycle)]
            if "articulation_cmd_deg" in f:
                f = _thin(f)
                axes[0].plot(f["time_s"].to_numpy(dtype=float), f["articulation_cmd_deg"].to_numpy(dtype=float),
                             color="k", ls="--", lw=0.9, label="command")
                break
        for arch in archs:
            f = _thin(frames[(arch, cycle)])
            t = f["time_s"].to_numpy(dtype=float)
            color = arch_color(run, arch)
            label = f"{arch}{_status_note(rows.get((arch, cycle), {}))}"
            if "articulation_deg" in f:
                axes[0].plot(t, f["articulation_deg"].to_numpy(dtype=float), color=color, lw=1.2, label=label)
            if "shaft_power_W" in f:
                axes[1].plot(t, f["shaft_power_W"].to_numpy(dtype=float) / 1e3, color=color, lw=1.2, label=label)
            if has_p:
                for col, ls in (("p_A_bar", "-"), ("p_B_bar", "--"), ("p_LP_bar", ":")):
                    if col in f:
                        axes[2].plot(t, f[col].to_numpy(dtype=float), color=color, ls=ls, lw=1.1)
        axes[0].set_ylabel("Articulation angle [deg]")
        axes[0].legend(loc="best", frameon=False, ncol=min(len(archs) + 1, 4))
        axes[0].set_title("Articulation angle")
        axes[1].set_ylabel("Shaft power [kW]")
        axes[1].set_title("Engine shaft power taken by the steering")
        axes[1].legend(loc="best", frameon=False, ncol=min(len(archs), 4))
        if has_p:
            axes[2].set_ylabel("Pressure [bar]")
            axes[2].set_title("Chamber pressures")
            handles = [Line2D([], [], color=arch_color(run, a), lw=1.2, label=a) for a in has_p]
            handles += [Line2D([], [], color="k", ls="-", label="$p_A$"),
                        Line2D([], [], color="k", ls="--", label="$p_B$")]
            if any("p_LP_bar" in frames[(a, cycle)] for a in has_p):
                handles.append(Line2D([], [], color="k", ls=":", label="$p_{LP}$"))
            axes[2].legend(handles=handles, loc="best", frameon=False, ncol=min(len(handles), 5))
        axes[-1].set_xlabel("Time [s]")
        fig.suptitle(f"Architectures compared on {cycle}", fontsize=11)
        _tight_layout(fig)
        path = _save(fig, out_dir / f"overlay__{safe_name(cycle)}.png")
    caption = f"{cycle}: articulation angle, engine shaft power"
    caption += (" and chamber pressures (solid p_A, dashed p_B, dotted low-pressure side)" if has_p else "")
    caption += " of every architecture with a recorded time series, overlaid."
    return path, caption


# ------------------------------------------------------------------ all of them
# A second process draws a share of the figures where there are at least this many and a core
# for it: a spawned interpreter costs about 1 CPU-second (matplotlib's and pandas' imports, the
# run's files read again) before it draws, which the default comparison's 16 figures (about
# 6 CPU-seconds) repay and one run's 4 figures (about 1) do not.
PARALLEL_MIN_FIGURES = 8

# one figure to draw: (kind, what, function, its arguments before out_dir, cycle, architecture)
Job = tuple[str, str, Any, tuple, "str | None", "str | None"]


def _jobs(run: RunFiles) -> list[Job]:
    """Every figure the run's files allow, in report order (reads the time series it needs)."""
    rows = run.rows0
    jobs: list[Job] = []
    if rows:
        jobs.append(("comparison", "energy-per-loss-category", energy_bars_figure, (run, rows), None, None))
    frames = {}
    for cycle in run.cycles:
        cyc_rows = {k: v for k, v in rows.items() if k[1] == cycle}
        if cyc_rows:
            jobs.append(("loss_flow", f"loss-flow ({cycle})", loss_flow_figure, (run, cycle, cyc_rows), cycle, None))
        cyc_frames = {}
        for arch in run.architectures:
            if (arch, cycle) in rows:
                f = run.timeseries(arch, cycle)
                if f is not None:
                    cyc_frames[(arch, cycle)] = f
        frames.update(cyc_frames)
        if cyc_frames:
            jobs.append(("overlay", f"overlay ({cycle})", overlay_figure, (run, cycle, rows, cyc_frames), cycle, None))
    for cycle in run.cycles:
        for arch in run.architectures:
            if (arch, cycle) in frames:
                jobs.append(("timeseries", f"time-series ({arch} on {cycle})", timeseries_figure,
                             (run, rows[(arch, cycle)], frames[(arch, cycle)]), cycle, arch))
    return jobs


def _draw(job: Job, out_dir: Path) -> dict[str, Any] | str:
    """One figure: its entry for the report, or the sentence saying why it could not be drawn."""
    kind, what, fn, args, cycle, arch = job
    try:
        path, caption = fn(*args, out_dir)
    except Exception as exc:  # a figure that fails must not take the report down with it
        return f"The {what} figure could not be drawn ({type(exc).__name__}: {exc})."
    return {"path": Path(path), "caption": caption, "kind": kind, "cycle": cycle, "architecture": arch}


def _draw_share(run_dir: str, out_dir: str, whats: list[str], share: list[int]) -> list[dict[str, Any] | str] | None:
    """The second process's part: the run folder read again, its figures ``share`` (indices into
    the report order) drawn; None where the folder no longer gives the figures ``whats`` that the
    calling process planned (it draws them itself then)."""
    from .loading import load_run

    jobs = _jobs(load_run(run_dir))
    if [j[1] for j in jobs] != whats:
        return None
    return [_draw(jobs[i], Path(out_dir)) for i in share]


def _second_process(run: RunFiles, n_jobs: int) -> Path | None:
    """The run's folder where a second process should draw a share of its figures, else None."""
    run_dir = getattr(run, "dir", None)
    if n_jobs < PARALLEL_MIN_FIGURES or not isinstance(run_dir, Path):
        return None
    if os.environ.get("EFFCOMPARE_REPORT_WORKERS", "1").strip().lower() not in ("auto", "2"):
        return None
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return run_dir if cores >= 2 else None


def draw_all(run: RunFiles, out_dir: Path) -> tuple[list[dict[str, Any]], list[str]]:
    """Draw every figure the run's files allow.

    Returns ``(figures, problems)``: ``figures`` is a list of dicts (``path``, ``caption``,
    ``kind``: comparison | loss_flow | overlay | timeseries, ``cycle``, ``architecture``) in
    report order; ``problems`` lists one sentence for each figure that could not be drawn.

    With ``EFFCOMPARE_REPORT_WORKERS`` ``auto`` (the command line's default) or ``2``,
    :data:`PARALLEL_MIN_FIGURES` figures or more, two cores and a run read from a folder
    (``report.loading.RunData``), a spawned process draws every second figure from the folder's
    files while this one draws the rest. Unset or ``1``: all in this process (the default for
    the API, as a spawned process re-imports the caller's main module, which a script may not
    guard with ``if __name__ == "__main__":``).
    Each PNG is the same either way: every figure is drawn from the same files by the same code;
    the report lists them in the same order. Where the second process fails, this one draws its
    share.
    """
    out_dir = Path(out_dir)
    jobs = _jobs(run)
    results: dict[int, dict[str, Any] | str] = {}
    run_dir = _second_process(run, len(jobs))
    share = list(range(1, len(jobs), 2)) if run_dir is not None else []
    pool, future = None, None
    if share:
        try:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            from ..interrupt import quiet_resource_tracker, start_workers

            quiet_resource_tracker()
            pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
            start_workers(pool)
            future = pool.submit(_draw_share, str(run_dir), str(out_dir), [j[1] for j in jobs], share)
        except Exception:  # no second process: every figure here
            future = None
    try:
        mine = [i for i in range(len(jobs)) if future is None or i not in share]
        for i in mine:
            results[i] = _draw(jobs[i], out_dir)
        if future is not None:
            try:
                theirs = future.result()
            except Exception:
                theirs = None
            if theirs is not None and len(theirs) == len(share):
                results.update(zip(share, theirs, strict=True))
        for i in range(len(jobs)):  # whatever the second process did not draw
            if i not in results:
                results[i] = _draw(jobs[i], out_dir)
    finally:
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)
    figures = [r for _, r in sorted(results.items()) if isinstance(r, dict)]
    problems = [r for _, r in sorted(results.items()) if isinstance(r, str)]
    return figures, problems
