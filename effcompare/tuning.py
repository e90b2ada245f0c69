"""Controller tuning: ``effcompare tune -a ARCH -c CYCLE [-c CYCLE]... [-o DIR]``.

The controller parameters an architecture declares (``Architecture.tunable``, parameter paths)
are chosen to minimise a weighted sum of normalised terms over the given cycles, started from
the parameter file's values:

    J = w_t * MS_track / MS_track0 + w_o * MS_over / MS_track0 + w_e * E / E0 + penalty * sum(max(0, g_i)^2)

* ``MS_track``: the mean square articulation tracking error over the cycles (the solver's
  ``tracking_sq`` integral over the summed durations; its square root is summary.csv's
  ``tracking_rms_deg``),
* ``MS_over``: the mean square overshoot: the articulation past its command in the direction
  the command last moved (max(0, d (phi - cmd)), d = +1 after a rise of the command, -1 after a
  fall, 0 before its first move), over the recorded samples. Normalised by the start's tracking
  mean square, so that a start without overshoot does not divide by zero, and it is smooth:
  the square of a ramp,
* ``E``: the shaft energy over the cycles,
* ``g_i``: the normalised violations of the architecture's declared limits (``limits.py``,
  those that apply to the start's runs: peak pressure below the relief, the low pressure, the
  tracking requirement, the motor current ...), a penalty as in ``size --refine``.

``MS_track0`` and ``E0`` are the start's values, so J = w_t + w_o * MS_over0 / MS_track0 + w_e
there (plus the start's penalty). Default weights: 1, 1, 1 (``--weight-tracking``,
``--weight-overshoot``, ``--weight-energy``).

Gradients (effcompare/optimise.py, shared with ``size --refine``): through the fixed-step solver
(ROS2 at ``--dt``, inside ``lax.scan``, a smooth function of the parameters), by forward mode
(``jax.jacfwd``) for a few gains and reverse mode (``jax.grad`` through the scans: one pass back
for any number, e.g. a gain table) for more (``FORWARD_MAX``); scipy's L-BFGS-B inside each
parameter's declared min/max, intersected with a trust range (``span``: a start value x0 > 0 is
kept within [x0 / span, x0 * span], one at 0 within [0, span x 1 SI unit]) that keeps the gains
where the fixed step follows the adaptive solution. The tuned gains are then run through the
adaptive solver (``compare``'s) on every cycle, before and after, and both objectives are
reported: the fixed step's (what was minimised) and the adaptive solver's (what ``compare``
will see).

A parameter whose value is an array (a gain table over engine speed) is tuned elementwise, each
element a variable of its own (labelled ``PATH[i]``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd

from .cases import TUNED_SOURCE
from .errors import InputError

if TYPE_CHECKING:
    from .architectures import Architecture
    from .arrays import Values
    from .cases import Case
    from .cycles import Cycle
    from .limits import Limit
    from .params import ParamSet

WEIGHTS = {"tracking": 1.0, "overshoot": 1.0, "energy": 1.0}  # the objective's default weights
PENALTY = 200.0  # the limits' penalty factor (as size --refine)
SPAN = 4.0  # the trust range's factor around each start value
MAXITER = 15  # L-BFGS-B iterations
# gradient "auto": forward mode up to this many variables. Its program compiles faster: dc_pump on a
# 1.2 s cycle, two gains, 2 shared cores: forward 71 s to compile, 0.32 s per value and gradient;
# reverse 181 s and 0.39 s (the same gradient to 9 digits)
FORWARD_MAX = 8
TERMS = ("tracking", "overshoot", "energy", "limits")


# ---------------------------------------------------------------------------- variables
@dataclasses.dataclass(frozen=True)
class Element:
    """One variable of the optimisation: a scalar parameter, or one element of an array one."""

    path: str
    index: tuple[int, ...] | None = None

    @property
    def label(self) -> str:
        return self.path if self.index is None else f"{self.path}[{', '.join(map(str, self.index))}]"


def _elements(ps, paths: Sequence[str]) -> tuple[list[Element], np.ndarray]:
    """The variables of ``paths`` (an array parameter elementwise) and their SI start values."""
    elems, x0 = [], []
    for path in paths:
        value = np.asarray(ps.params[path].value_si, dtype=float)
        if value.ndim == 0:
            elems.append(Element(path))
            x0.append(float(value))
        else:
            for idx in np.ndindex(value.shape):
                elems.append(Element(path, tuple(int(i) for i in idx)))
                x0.append(float(value[idx]))
    return elems, np.array(x0, dtype=float)


def _assemble(ps, elems: Sequence[Element], x) -> dict[str, Any]:
    """{path: value} from the variables ``x`` (jax or numpy): array parameters rebuilt whole."""
    import jax.numpy as jnp

    out: dict[str, Any] = {}
    for i, e in enumerate(elems):
        if e.index is None:
            out[e.path] = x[i]
        else:
            base = out.get(e.path)
            if base is None:
                base = jnp.asarray(ps.params[e.path].value_si, dtype=float)
            out[e.path] = base.at[e.index].set(x[i])
    return out


def _bounds(ps, elems: Sequence[Element], x0: np.ndarray, span: float) -> list[tuple[float, float]]:
    """SI bounds per variable: the declared min/max (positive: above 0), within the trust range."""
    out = []
    for e, v in zip(elems, x0, strict=True):
        p = ps.params[e.path]
        lo = p.minimum_si if p.minimum_si is not None else -math.inf
        hi = p.maximum_si if p.maximum_si is not None else math.inf
        if v > 0:
            t_lo, t_hi = v / span, v * span
        elif v < 0:
            t_lo, t_hi = v * span, v / span
        else:
            t_lo, t_hi = -span, span
        lo, hi = max(lo, t_lo), min(hi, t_hi)
        if p.positive:
            lo = max(lo, 1e-9 * max(abs(v), 1.0))
        out.append((lo, hi))
    return out


# ---------------------------------------------------------------------------- the terms
def command_direction(cycle: Cycle, t: np.ndarray) -> np.ndarray:
    """+1 / -1: the way the articulation command last moved at the times ``t`` (from the cycle's
    start); 0 before its first move."""
    tt = np.asarray(cycle.time - cycle.time[0], dtype=float)
    c = np.asarray(cycle.articulation_cmd, dtype=float)
    if tt.size < 2:
        return np.zeros_like(np.asarray(t, dtype=float))
    slope = np.diff(c) / np.maximum(np.diff(tt), 1e-12)
    sign = np.where(np.abs(slope) > 1e-6, np.sign(slope), 0.0)  # [rad/s]: a hold is not a move
    last = np.maximum.accumulate(np.where(sign != 0.0, np.arange(sign.size), -1))
    held = np.where(last >= 0, sign[np.maximum(last, 0)], 0.0)
    seg = np.clip(np.searchsorted(tt, np.asarray(t, dtype=float), side="right") - 1, 0, sign.size - 1)
    return held[seg]


def overshoot_ms(direction: Values, phi: Values, cmd: Values, xp: ModuleType = np) -> Values:
    """Mean square of max(0, d (phi - cmd)) over the samples [rad^2] (``xp``: numpy or jax.numpy)."""
    o = xp.maximum(direction * (phi - cmd), 0.0)
    return xp.mean(o * o)


def adaptive_terms(case: Case, row: Mapping, frame: pd.DataFrame, limits: Sequence[Limit]) -> dict[str, float]:
    """The objective's raw terms of one adaptive run (a summary row and its time series)."""
    from .limits import evaluate

    d = command_direction(case.cycle, frame["time_s"].to_numpy())
    phi = np.radians(frame["articulation_deg"].to_numpy())
    cmd = np.radians(frame["articulation_cmd_deg"].to_numpy())
    metrics = dict(row)
    pen = sum(max(0.0, -v.margin) ** 2 for v in evaluate(limits, metrics, case.paramset) if math.isfinite(v.margin))
    duration = float(row["duration_s"])
    return {
        "duration": duration,
        "tracking_sq": math.radians(float(row["tracking_rms_deg"])) ** 2 * duration,
        "overshoot_sq": float(overshoot_ms(d, phi, cmd)) * duration,
        "energy": float(row["shaft_energy_J"]),
        "limits": float(pen),
    }


def _combine_terms(parts: Sequence[Mapping[str, float]]) -> dict[str, float]:
    """Raw terms over the cycles: mean squares over the summed durations, energy and penalty summed."""
    total = sum(p["duration"] for p in parts)
    return {
        "ms_track": sum(p["tracking_sq"] for p in parts) / total,
        "ms_over": sum(p["overshoot_sq"] for p in parts) / total,
        "energy": sum(p["energy"] for p in parts),
        "limits": sum(p["limits"] for p in parts),
    }


def _normalised(raw: Mapping[str, float], ref: Mapping[str, float], weights: Mapping[str, float],
                penalty: float) -> dict[str, float]:
    """The weighted, normalised terms and their sum (``objective``)."""
    t = {
        "tracking": weights["tracking"] * raw["ms_track"] / ref["ms_track"],
        "overshoot": weights["overshoot"] * raw["ms_over"] / ref["ms_track"],
        "energy": weights["energy"] * raw["energy"] / ref["energy"],
        "limits": penalty * raw["limits"],
    }
    t["objective"] = sum(t.values())
    return t


# ---------------------------------------------------------------------------- result
@dataclasses.dataclass(frozen=True)
class Tuning:
    """A tuned controller: ``parameters`` (tune.csv: parameter, start, tuned, unit, in the file's
    units), ``objective`` (objective.csv: term, before, after, solver: the fixed step that was
    minimised and the adaptive solver that checks it), ``paramset`` (the tuned parameter set;
    ``tuned.toml`` is its file), ``runs`` (summary rows before and after, adaptive, per cycle),
    ``responses`` ({cycle: time_s, articulation_cmd_deg, before_deg, after_deg}), ``manifest``."""

    parameters: pd.DataFrame
    objective: pd.DataFrame
    paramset: Any
    runs: pd.DataFrame
    responses: Mapping[str, pd.DataFrame]
    manifest: dict
    # the minimised objective and its gradient at normalised variables (x / |start|, 1 for a
    # start at 0), and the start there: for checking the gradient against the objective
    _evaluate: Any = dataclasses.field(default=None, repr=False, compare=False)
    _start: Any = dataclasses.field(default=None, repr=False, compare=False)

    def write(self, dir: str | Path, overwrite: bool = False) -> Path:
        """tuned.toml, tune.csv, objective.csv, runs.csv, responses_CYCLE.png, report.md and
        manifest.json into ``dir`` (written beside it and moved into place whole, as every
        command's folder; a ``dir`` that holds files is refused unless ``overwrite``)."""
        from .rundir import write_folder

        return write_folder(Path(dir), self._write, overwrite=overwrite)

    def _write(self, out: Path) -> None:
        from .cases import atomic_write_csv, atomic_write_text
        from .params import param_file_text

        atomic_write_text(out / "tuned.toml", param_file_text(self.paramset))
        atomic_write_csv(out / "tune.csv", self.parameters)
        atomic_write_csv(out / "objective.csv", self.objective)
        atomic_write_csv(out / "runs.csv", self.runs)
        figures = [_response_figure(out, name, frame) for name, frame in self.responses.items()]
        atomic_write_text(out / "report.md", _report(self, figures))
        atomic_write_text(out / "manifest.json", json.dumps(self.manifest, indent=2, default=str))


def _response_figure(out: Path, cycle: str, frame: pd.DataFrame) -> str:
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from .names import file_name

    fig = Figure(figsize=(8, 3.6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(111)
    t = frame["time_s"]
    ax.plot(t, frame["articulation_cmd_deg"], color="black", lw=1.0, ls="--", label="command")
    ax.plot(t, frame["before_deg"], color="0.7", lw=3.0, label="start gains")  # wide: visible under the tuned
    ax.plot(t, frame["after_deg"], color="tab:blue", lw=1.2, label="tuned gains")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("articulation [deg]")
    ax.set_title(f"{cycle}: articulation against its command (adaptive solver)")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    name = f"responses_{file_name(cycle)}.png"
    tmp = out / f".{name}.tmp"
    fig.savefig(tmp, dpi=110, format="png")
    tmp.replace(out / name)
    return name


def _md_table(frame: pd.DataFrame) -> str:
    def cell(v):
        return f"{v:.6g}" if isinstance(v, (float, np.floating)) else str(v)

    lines = ["| " + " | ".join(frame.columns) + " |", "|" + "---|" * len(frame.columns)]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in frame.itertuples(index=False)]
    return "\n".join(lines)


def _report(t: Tuning, figures: Sequence[str]) -> str:
    m = t.manifest
    w = m["weights"]
    obj = t.objective
    fixed = obj[obj.solver == "fixed"].set_index("term")
    adap = obj[obj.solver == "adaptive"].set_index("term")
    better_fixed = fixed.loc["objective", "after"] <= fixed.loc["objective", "before"]
    better_adaptive = adap.loc["objective", "after"] <= adap.loc["objective", "before"]
    after_status = t.runs[t.runs.gains == "tuned"]
    lines = [
        f"# Controller tuning: {m['architecture']}",
        "",
        f"Cycles: {', '.join(m['cycles'])}. Parameters tuned: {', '.join(f'`{p}`' for p in m['paths'])}.",
        "",
        "Objective (normalised by the start's values; effcompare/tuning.py): "
        f"{w['tracking']:g} x MS tracking error / start + {w['overshoot']:g} x MS overshoot / start's MS tracking "
        f"error + {w['energy']:g} x shaft energy / start + {m['penalty']:g} x sum of squared limit violations "
        f"({', '.join(m['limits']) or 'none applied'}).",
        "",
        f"Gradients: {m['gradient']} mode through the fixed-step solver (ROS2, dt = {m['dt_s']:g} s); "
        f"L-BFGS-B, {m['iterations']} iterations, {m['evaluations']} evaluations ({m['message']}).",
        "",
        "## Parameters",
        "",
        _md_table(t.parameters),
        "",
        "## Objective",
        "",
        "`fixed`: the fixed-step runs that were minimised; `adaptive`: the same gains through the adaptive "
        "solver that `compare` uses (normalised by its own start values).",
        "",
        _md_table(obj),
        "",
        "The objective " + ("fell" if better_fixed else "did NOT fall") + " on the fixed step and "
        + ("fell" if better_adaptive else "did NOT fall") + " on the adaptive solver.",
        "",
        "## Runs (adaptive solver)",
        "",
        _md_table(t.runs),
        "",
    ]
    bad = after_status[after_status.status != "ok"]
    if not bad.empty:
        lines += ["Tuned gains that do not finish ok: "
                  + "; ".join(f"{r.cycle}: {r.status} ({r.reason})" for r in bad.itertuples()), ""]
    if m["iterations"] == 0 or np.array_equal(np.asarray(list(m["tuned_si"].values())),
                                              np.asarray(list(m["start_si"].values()))):
        lines += [f"The optimiser made no progress from the start (scipy: {m['message'] or 'no message'}): the "
                  "tuned gains are the start's. A line search that finds no decrease along the gradient "
                  "(ABNORMAL) means the fixed-step objective is not smooth enough there at this --dt, or the "
                  "start is a minimum within the bounds.", ""]
    lines += ["## Responses", ""]
    lines += [f"![{f}]({f})" for f in figures]
    lines += ["", "`tuned.toml` is a self-contained parameter file with the tuned gains (each one's source says "
              "how it was obtained): `effcompare simulate -a tuned.toml -c CYCLE`.", ""]
    return "\n".join(lines)


# ---------------------------------------------------------------------------- tune
def _check_weights(weights: Mapping[str, float] | None) -> dict[str, float]:
    w = dict(WEIGHTS)
    for k, given in (weights or {}).items():
        v: Any = given
        if k not in WEIGHTS:
            raise InputError(f"weight '{k}' is not one of {', '.join(WEIGHTS)}", key=f"--weight-{k}")
        try:
            v = float(v)
        except (TypeError, ValueError):
            v = float("nan")
        if not (math.isfinite(v) and v >= 0.0):
            raise InputError(f"--weight-{k} {given!r} is not allowed: it must be a number >= 0", key=f"--weight-{k}")
        w[k] = v
    if not any(w.values()):
        raise InputError("the weights are all 0: nothing to minimise", key="--weight-tracking")
    return w


def tune(
    architecture: str | os.PathLike[str] | ParamSet | Architecture,
    cycles: Sequence,
    overrides: Mapping[str, Any] | None = None,
    weights: Mapping[str, float] | None = None,
    *,
    parameters: Sequence[str] | None = None,
    maxiter: int = MAXITER,
    penalty: float = PENALTY,
    span: float = SPAN,
    dt: float | None = None,
    gradient: str = "auto",
    argv: Sequence[str] | None = None,
) -> Tuning:
    """Tune an architecture's controller on ``cycles`` (module docstring).

    ``architecture``: a name, a parameter file, a ParamSet or an architecture object;
    ``cycles``: cycle references (names, files, logs, Cycles, DataFrames); ``overrides``: {PATH:
    value} as ``--set``; ``weights``: {"tracking" | "overshoot" | "energy": weight >= 0} over the
    defaults (``WEIGHTS``); ``parameters``: the paths to tune (default: every
    ``Architecture.tunable`` path); ``dt``: the fixed step [s] of the gradient runs (default
    SolverOptions' 5e-4); ``gradient``: "forward" (``jax.jacfwd``), "reverse" (``jax.grad``) or
    "auto" (forward up to ``FORWARD_MAX`` variables, reverse above).
    """
    import jax.numpy as jnp

    from . import cases as study
    from .architectures.registry import as_architecture, build
    from .cycles import as_cycle
    from .optimise import applicable_limits, fixed_step, limit_penalty, minimize, run_fixed, value_and_grad
    from .solver import SolverOptions

    started = study.now_utc()
    w = _check_weights(weights)
    if not cycles:
        raise InputError("give at least one cycle (-c CYCLE)", key="-c")
    if gradient not in ("auto", "reverse", "forward"):
        raise InputError(f"--gradient {gradient!r} is not one of auto, forward, reverse", key="--gradient")
    for key, v, low in (("--maxiter", maxiter, 1), ("--span", span, 1.0), ("--penalty", penalty, 0.0)):
        ok = isinstance(v, (int, float)) and math.isfinite(v) and (v > low if key == "--span" else v >= low)
        if key == "--maxiter":
            ok = ok and float(v).is_integer()
        if not ok:
            raise InputError(f"{key} {v!r} is not allowed: it must be "
                             + {"--maxiter": "a whole number >= 1", "--span": "a number above 1",
                                "--penalty": "a number >= 0"}[key], key=key)
    if dt is not None and not (math.isfinite(dt) and 0.0 < dt < 0.05):
        raise InputError(f"--dt {dt!r} is not allowed: it must be a positive step below 0.05 s", key="--dt")
    arch, ps = as_architecture(architecture)
    if overrides:
        ps = ps.with_overrides(dict(overrides))
        arch = build(ps)
    from .cases import tunable_paths

    declared = tunable_paths(arch, ps)  # the gains of the controller this parameter set selects
    if not declared:
        raise InputError(f"architecture '{ps.architecture}' declares no tunable controller parameters",
                         key="-a")
    paths = list(parameters) if parameters else list(declared)
    for path in paths:
        if path not in declared:
            raise InputError(
                f"key '{path}': not a tunable parameter of architecture '{ps.architecture}' "
                f"(tunable: {', '.join(declared)})", file="--param", key=path)
        if path not in ps.params:
            raise InputError(f"key '{path}': the parameter file does not define this tunable parameter",
                             file=str(ps.sources[0]) if ps.sources else None, key=path)
    cycle_objs = [as_cycle(c) for c in cycles]
    names = [c.name for c in cycle_objs]
    if len(set(names)) != len(names):
        raise InputError(f"cycle '{next(n for n in names if names.count(n) > 1)}' is given twice", key="-c")
    cases = [study.Case(ps.name, arch, ps, c) for c in cycle_objs]
    adaptive = SolverOptions()
    opts = fixed_step(SolverOptions() if dt is None else SolverOptions(dt=float(dt)), record=True)

    # the start through the adaptive solver: the limits that apply, and the responses before
    print(f"effcompare: tune {ps.name} ({', '.join(paths)}) on {', '.join(names)}: the start gains ...",
          file=sys.stderr, flush=True)
    before = [study.simulate_case(c, adaptive) for c in cases]
    limits: list = []
    for row, _, _ in before:
        for lim in applicable_limits(arch, row):
            if lim not in limits:
                limits.append(lim)

    elems, x0_si = _elements(ps, paths)
    if gradient == "auto":
        gradient = "forward" if len(elems) <= FORWARD_MAX else "reverse"
    scale = np.where(x0_si != 0.0, np.abs(x0_si), 1.0)
    bounds_si = _bounds(ps, elems, x0_si, span)
    directions = []
    for c in cases:
        n_out, _, _ = opts.grid(c.cycle.duration)
        directions.append(jnp.asarray(command_direction(c.cycle, np.linspace(0.0, c.cycle.duration, n_out + 1))))

    def raw_terms(xn):
        values = _assemble(ps, elems, xn * scale)
        parts = []
        for case, d in zip(cases, directions, strict=True):
            out, p = run_fixed(case, opts, values)
            s = out["series"]
            phi, cmd = jnp.radians(s["articulation_deg"]), jnp.radians(s["articulation_cmd_deg"])
            dur = case.cycle.duration
            parts.append({
                "duration": dur,
                "tracking_sq": out["integrals"]["tracking_sq"],
                "overshoot_sq": overshoot_ms(d, phi, cmd, xp=jnp) * dur,
                "energy": out["integrals"]["shaft"],
                "limits": limit_penalty(limits, out, p, case),
            })
        r = _combine_terms(parts)
        return jnp.stack([r["ms_track"], r["ms_over"], r["energy"], r["limits"]])

    def objective(xn, coef):
        r = raw_terms(xn)
        return jnp.dot(coef, r), r

    both = value_and_grad(objective, mode=gradient, has_aux=True)
    xn0 = x0_si / scale
    print("effcompare: compiling the gradient program and evaluating the start ...", file=sys.stderr, flush=True)
    (_, r0), _ = both(jnp.asarray(xn0), jnp.zeros(4))
    r0 = np.asarray(r0, dtype=float)
    if not np.all(np.isfinite(r0)):
        from .errors import RunError

        raise RunError("the start gains' fixed-step run is not finite: try a smaller --dt")
    ref_fixed = {"ms_track": max(float(r0[0]), 1e-30), "energy": float(r0[2]) if r0[2] != 0.0 else 1.0}
    coef = jnp.asarray([
        w["tracking"] / ref_fixed["ms_track"],
        w["overshoot"] / ref_fixed["ms_track"],
        w["energy"] / ref_fixed["energy"],
        penalty,
    ])
    bounds = [(lo / s, hi / s) for (lo, hi), s in zip(bounds_si, scale, strict=True)]
    print(f"effcompare: L-BFGS-B over {len(elems)} variables (at most {int(maxiter)} iterations) ...",
          file=sys.stderr, flush=True)
    def progress(k: int, value: float) -> None:
        print(f"  evaluation {k}: objective {value:.6g}", file=sys.stderr, flush=True)

    res = minimize(both, xn0, bounds, maxiter=int(maxiter), args=(coef,), has_aux=True, progress=progress)
    x_opt = res.x * scale
    # the raw terms at the optimum: the history's entry for that point (scipy returns an evaluated point)
    r1 = next((np.asarray(a, dtype=float) for x, _, a in reversed(res.history) if np.array_equal(x, res.x)), None)
    if r1 is None:
        (_, r1), _ = both(jnp.asarray(res.x), coef)
        r1 = np.asarray(r1, dtype=float)

    def as_dict(r):
        return {"ms_track": float(r[0]), "ms_over": float(r[1]), "energy": float(r[2]), "limits": float(r[3])}

    fixed_before = _normalised(as_dict(r0), ref_fixed, w, penalty)
    fixed_after = _normalised(as_dict(r1), ref_fixed, w, penalty)

    # the tuned parameter set: each tuned value's source says how it was obtained
    objective_text = (f"{w['tracking']:g} x tracking + {w['overshoot']:g} x overshoot + {w['energy']:g} x energy "
                      "(normalised mean squares and shaft energy, limits as penalties)")
    tuned_values = _assemble(ps, elems, x_opt)
    new_params = dict(ps.params)
    at_bound = {e.path for e, v, (lo, hi) in zip(elems, x_opt, bounds_si, strict=True) if v <= lo or v >= hi}
    for path in paths:
        p = ps.params[path]
        value = np.asarray(tuned_values[path], dtype=float)
        v_si: Any = float(value) if value.ndim == 0 else value
        unit = "" if p.unit == "1" else f" {p.unit}"
        start = f"{p.value:.6g}{unit}" if np.ndim(p.value_si) == 0 else f"{np.asarray(p.value_si).tolist()} (SI)"
        bound = " (at a bound of its range)" if path in at_bound else ""
        src = (f"{TUNED_SOURCE} on {', '.join(names)}, objective {objective_text}, from {start}{bound} "
               f"(its source: {p.source})")
        if value.ndim == 0:
            p.check(v_si, where="effcompare tune")
        new_params[path] = dataclasses.replace(p, value_si=v_si, source=src, origin="effcompare tune")
    tuned_ps = dataclasses.replace(ps, params=new_params)
    tuned_arch = build(tuned_ps)

    print("effcompare: the tuned gains through the adaptive solver ...", file=sys.stderr, flush=True)
    after = [study.simulate_case(study.Case(ps.name, tuned_arch, tuned_ps, c.cycle), adaptive) for c in cases]
    a_before = _combine_terms([adaptive_terms(c, r, f, limits) for c, (r, f, _) in zip(cases, before, strict=True)])
    a_after = _combine_terms([adaptive_terms(c, r, f, limits) for c, (r, f, _) in zip(cases, after, strict=True)])
    ref_adaptive = {"ms_track": max(a_before["ms_track"], 1e-30), "energy": a_before["energy"] or 1.0}
    ad_before = _normalised(a_before, ref_adaptive, w, penalty)
    ad_after = _normalised(a_after, ref_adaptive, w, penalty)

    obj_rows = []
    for solver, (nb, na, rb, ra) in (("fixed", (fixed_before, fixed_after, as_dict(r0), as_dict(r1))),
                                     ("adaptive", (ad_before, ad_after, a_before, a_after))):
        for term in (*TERMS, "objective"):
            obj_rows.append({"term": term, "before": nb[term], "after": na[term], "solver": solver})
        obj_rows.append({"term": "tracking_rms_deg", "before": math.degrees(math.sqrt(rb["ms_track"])),
                         "after": math.degrees(math.sqrt(ra["ms_track"])), "solver": solver})
        obj_rows.append({"term": "overshoot_rms_deg", "before": math.degrees(math.sqrt(rb["ms_over"])),
                         "after": math.degrees(math.sqrt(ra["ms_over"])), "solver": solver})
        obj_rows.append({"term": "shaft_energy_J", "before": rb["energy"], "after": ra["energy"], "solver": solver})
    from .units import from_si

    par_rows = []
    for e, v0, v1 in zip(elems, x0_si, x_opt, strict=True):
        unit = ps.params[e.path].unit
        par_rows.append({"parameter": e.label, "start": from_si(float(v0), unit), "tuned": from_si(float(v1), unit),
                         "unit": unit})
    run_rows = []
    for gains, results in (("start", before), ("tuned", after)):
        for row, _, _ in results:
            run_rows.append({"gains": gains, "cycle": row["cycle"], "status": row["status"],
                             "tracking_rms_deg": row["tracking_rms_deg"], "tracking_max_deg": row["tracking_max_deg"],
                             "shaft_energy_J": row["shaft_energy_J"], "fuel_g": row["fuel_g"],
                             "peak_pressure_bar": row["peak_pressure_bar"], "margin": row["margin"],
                             "limit": row["limit"], "reason": row["reason"]})
    responses = {}
    for c, (_, fb, _), (_, fa, _) in zip(cases, before, after, strict=True):
        if fb is None or fa is None:  # the adaptive runs record (``adaptive`` above): a fault of the code
            raise RuntimeError(f"tune: the run on {c.cycle.name} recorded no time series")
        responses[c.cycle.name] = pd.DataFrame({
            "time_s": fb["time_s"].to_numpy(),
            "articulation_cmd_deg": fb["articulation_cmd_deg"].to_numpy(),
            "before_deg": fb["articulation_deg"].to_numpy(),
            "after_deg": np.interp(fb["time_s"].to_numpy(), fa["time_s"].to_numpy(), fa["articulation_deg"].to_numpy()),
        })
    from . import __version__

    man = {
        "command": "tune",
        "command_line": list(sys.argv if argv is None else argv),
        "effcompare_version": __version__,
        "git_commit": study.git_commit(),
        "started": started,
        "finished": study.now_utc(),
        "architecture": ps.name,
        "architecture_class": ps.architecture,
        "cycles": names,
        "paths": paths,
        "variables": [e.label for e in elems],
        "weights": w,
        "penalty": penalty,
        "span": span,
        "limits": [lim.name for lim in limits],
        "gradient": gradient,
        "dt_s": opts.dt,
        "iterations": res.iterations,
        "evaluations": res.evaluations,
        "message": res.message,
        "start_si": {e.label: float(v) for e, v in zip(elems, x0_si, strict=True)},
        "tuned_si": {e.label: float(v) for e, v in zip(elems, x_opt, strict=True)},
        "bounds_si": {e.label: list(b) for e, b in zip(elems, bounds_si, strict=True)},
        "adaptive_solver": adaptive.describe(),
        "fixed_solver": opts.describe(),
        "overrides": {k: str(v) for k, v in (overrides or {}).items()},
    }
    for r in obj_rows:
        if r["term"] == "objective":
            print(f"effcompare: objective ({r['solver']}) {r['before']:.4f} -> {r['after']:.4f}", file=sys.stderr)
    return Tuning(
        parameters=pd.DataFrame(par_rows, columns=["parameter", "start", "tuned", "unit"]),
        objective=pd.DataFrame(obj_rows, columns=["term", "before", "after", "solver"]),
        paramset=tuned_ps,
        runs=pd.DataFrame(run_rows),
        responses=responses,
        manifest=man,
        _evaluate=lambda xn: _value_grad(both, xn, coef),
        _start=xn0,
    )


def _value_grad(both, xn, coef) -> tuple[float, np.ndarray]:
    import jax.numpy as jnp

    (v, _), g = both(jnp.asarray(xn, dtype=float), coef)
    return float(v), np.asarray(g, dtype=float)
