"""Feasibility limits and sizing axes: declared once per architecture, read by every command.

An architecture lists its limits (:class:`Limit`: a metric of the run, a threshold read from its
parameter file, a direction) as ``Architecture.limits``; the limits every architecture shares
(the articulation requirement, the engine's full-load torque or, governed, its speed droop) are
:data:`COMMON_LIMITS`. From
that one declaration come

* the ``status``/``reason`` of ``simulate``, ``compare`` and ``size`` (:func:`check`),
* the normalised ``margin`` of each run and sweep variant and the ``limit`` it is measured
  against (:func:`check`, :func:`batch_margins`, vectorised over a sweep's rows),
* the constraint of ``size --refine`` (:func:`violations`: differentiable, on jax metrics),
* the thresholds a sweep's manifest and report list (:func:`describe`).

Metrics are the summary row's columns (``tracking_max_deg``, ``peak_pressure_bar``,
``min_low_pressure_bar``, ``peak_motor_current_A``, ...), in the unit their name carries; a
metric that is missing or NaN (a pressure of the electric drive) leaves its limit out.
Thresholds are SI values of parameter paths (a sum when several paths make one threshold, as a
relief that opens at its setting above the low-pressure side), times ``share``.

The margin of one limit is its slack over a scale (by default the threshold's magnitude):
``(threshold - value) / scale`` for a ``max`` limit, ``(value - threshold) / scale`` for a
``min`` limit; > 0 inside the feasible region. A run's margin is the smallest over its limits.

:class:`SizingAxis` names a parameter an architecture is sized by (the ``size`` command's
default grid, and the limit that axis sizes against).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, Protocol, cast

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

    from .arrays import Values
    from .paramtree import ParamTree


class ParamValues(Protocol):
    """What the limits read of a parameter set: a ParamSet, or one sweep variant's view of one
    (cases._Variant: the variant's own values of the swept paths, the set's everything else)."""

    @property
    def architecture(self) -> str: ...

    @property
    def params(self) -> Mapping[str, Any]: ...

    @property
    def sources(self) -> tuple[Path, ...]: ...

    def value(self, path: str) -> float: ...

BAR = 1e5


@dataclasses.dataclass(frozen=True)
class Limit:
    """One feasibility limit of an architecture.

    name : short identifier (the ``limit`` column of summary.csv and sweep.csv)
    metric : summary-row key it reads (its unit in the name)
    threshold : parameter paths whose SI values add up to the threshold, or a constant [SI]
    direction : ``"max"`` (the metric must stay below) or ``"min"`` (must stay above)
    quantity : what the metric is, as a reason says it ("peak pressure")
    unit : unit the reason shows the metric in
    what : what the threshold is ("the relief opening pressure"); empty: the paths name it
    si_to_metric : metric units per SI unit of the threshold (1e-5 for Pa -> bar)
    share : the threshold is this share of the parameters' value (1 = the value itself)
    inclusive : reaching the threshold already breaks the limit (a relief that opens)
    shown : displayed units per metric unit (1e-3 for W -> kW)
    digits : decimals shown in the reason
    consequence : why it matters, appended to the reason
    scale : margin normaliser [metric units] from the parameter set; default |threshold|
    when : metric key holding the time [s] the limit was first broken, where the run knows it
    message : reason template overriding the default ({value}, {threshold}, {excess}, {when},
        {source}, {what}, {quantity} are filled in, each with its unit)
    """

    name: str
    metric: str
    threshold: tuple[str, ...] | float
    direction: str
    quantity: str
    unit: str
    what: str = ""
    si_to_metric: float = 1.0
    share: float = 1.0
    inclusive: bool = False
    shown: float = 1.0
    digits: int = 1
    consequence: str = ""
    scale: Callable | None = None
    when: str | None = None
    message: str | None = None

    def __post_init__(self):
        if self.direction not in ("max", "min"):
            raise ValueError(f"Limit {self.name!r}: direction must be 'max' or 'min', not {self.direction!r}")
        if isinstance(self.threshold, str):
            object.__setattr__(self, "threshold", (self.threshold,))

    @property
    def paths(self) -> tuple[str, ...]:
        return self.threshold if isinstance(self.threshold, tuple) else ()

    def threshold_value(self, get: Callable[[str], object]) -> Values:
        """Threshold in metric units; ``get(path)`` gives a parameter's SI value (a float, an
        array over variants, or a traced jax value)."""
        if isinstance(self.threshold, tuple):
            total: Any = 0.0
            for p in self.threshold:
                total = total + get(p)
        else:
            total = self.threshold
        return total * (self.share * self.si_to_metric)

    def scale_value(self, ps: ParamValues, threshold: Values) -> Values:
        if self.scale is not None:
            return self.scale(ps)
        # abs of the union: mypy joins the float, ndarray and jax.Array results to object
        return cast("Values", abs(threshold))

    def source(self, ps: ParamValues | None = None) -> str:
        """How the threshold is made, e.g. ``0.98 x limits.motor_current (400 A)``."""
        if not isinstance(self.threshold, tuple):
            return ""
        text = " + ".join(self.threshold)
        if self.share != 1.0:
            full = ""
            if ps is not None:
                full = " " + self._fmt(self.threshold_value(ps.value) / self.share)
            text = f"{self.share:g} x {text}{full}"
        return text

    def _fmt(self, v) -> str:
        return f"{float(v) * self.shown:.{self.digits}f} {self.unit}"

    def reason(self, value: float, threshold: float, ps: ParamValues | None = None, when: float | None = None) -> str:
        """The reason text of a broken limit: which limit, by how much, when if known."""
        excess = value - threshold if self.direction == "max" else threshold - value
        when_txt = f", first at t = {when:.2f} s" if when is not None and math.isfinite(when) else ""
        fields = dict(value=self._fmt(value), threshold=self._fmt(threshold), excess=self._fmt(excess),
                      when=when_txt, source=self.source(ps), what=self.what, quantity=self.quantity)
        if self.message:
            text = self.message.format(**fields)
        else:
            against = f"{self.what} {fields['threshold']}" + (f" ({fields['source']})" if fields["source"] else "")
            if not self.what:
                against = f"{fields['source']} {fields['threshold']}".strip()
            if self.direction == "max":
                verb = "reached" if self.inclusive else "exceeds"
                text = f"{self.quantity} {fields['value']} {verb} {against}, {fields['excess']} over{when_txt}"
            else:
                text = f"{self.quantity} fell to {fields['value']}, below {against}, {fields['excess']} under{when_txt}"
        return f"{text} {self.consequence}" if self.consequence else text

    def against(self, value: float, threshold: float, ps: ParamValues | None = None) -> str:
        """What a margin is measured against, e.g. ``tracking error 2.10 deg against
        requirement.tracking_max 3.00 deg``."""
        src = self.source(ps)
        thr = self._fmt(threshold)
        target = f"{self.what} {thr}" + (f" ({src})" if src else "") if self.what else f"{src} {thr}".strip()
        return f"{self.quantity} {self._fmt(value)} against {target}"

    def broken(self, value: Values, threshold: Values) -> Values:
        """True where the value breaks the limit (numpy or jax arrays, or floats)."""
        if self.direction == "max":
            return value >= threshold if self.inclusive else value > threshold
        return value <= threshold if self.inclusive else value < threshold

    def slack(self, value: Values, threshold: Values, scale: Values) -> Values:
        """Normalised margin: > 0 inside, < 0 outside."""
        d = threshold - value if self.direction == "max" else value - threshold
        return d / scale


def _full_load_peak(ps) -> float:
    """Largest torque of the engine's full-load curve [N m] (the engine limit's margin scale)."""
    from .engine import engine_model

    fl = engine_model(ps).full_load
    return float(np.max(fl.torque)) if fl is not None else float("nan")


# --------------------------------------------------------------------------------- shared limits
TRACKING = Limit(
    name="tracking",
    metric="tracking_max_deg",
    threshold=("requirement.tracking_max",),
    direction="max",
    quantity="tracking error",
    unit="deg",
    si_to_metric=180.0 / math.pi,
    digits=2,
)

ENGINE_OVERLOAD = Limit(
    name="engine_torque",
    metric="engine_torque_margin_Nm",
    threshold=0.0,
    direction="min",
    quantity="engine torque margin (engine.full_load torque less base and steering torque; prescribed speed)",
    unit="N m",
    scale=_full_load_peak,
    when="engine_overload_first_s",
    message=(
        "engine overloaded: base torque plus steering torque exceeds the engine's full-load torque "
        "(engine.full_load) by up to {excess}{when}"
    ),
)

ENGINE_DROOP = Limit(
    name="engine_droop",
    metric="engine_droop_max_pct",
    threshold=("engine.droop_max",),
    direction="max",
    quantity="engine speed droop below the governor's set point",
    unit="%",
    si_to_metric=100.0,
    digits=2,
    when="engine_droop_first_s",
    consequence="(the engine leaves its governor range and lugs toward stall)",
)

# every architecture is held to these, after its own limits (an own limit is usually the cause
# when the articulation cannot follow too). The engine's: the full-load torque with the
# prescribed speed (engine.governor = prescribed), the speed droop with the governed engine (each
# metric is absent in the other mode, so its limit is left out)
COMMON_LIMITS: tuple[Limit, ...] = (TRACKING, ENGINE_OVERLOAD, ENGINE_DROOP)


# --------------------------------------------------------------------------------- evaluation
def _finite(x) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return x if math.isfinite(x) else float("nan")


@dataclasses.dataclass(frozen=True)
class Verdict:
    """One limit evaluated on one run."""

    limit: Limit
    value: float
    threshold: float
    margin: float
    broken: bool
    reason: str


def _getter(ps) -> Callable[[str], float]:
    """``ps.value`` with a message naming the limit's parameter when the file lacks it."""

    def get(path):
        if path not in ps.params:
            from .errors import InputError

            src = ps.sources[0] if getattr(ps, "sources", None) else None
            raise InputError(
                f"key '{path}': architecture '{ps.architecture}' declares a limit on this parameter, "
                "which the parameter file does not define",
                file=str(src) if src else None,
                key=path,
            )
        return ps.value(path)

    return get


def evaluate(limits: Sequence[Limit], metrics: Mapping, ps: ParamValues) -> list[Verdict]:
    """Each applicable limit on one run's metrics (a limit whose metric is missing or NaN is left out)."""
    out = []
    get = _getter(ps)
    for lim in limits:
        v = _finite(metrics.get(lim.metric, float("nan")))
        if math.isnan(v):
            continue
        thr = float(lim.threshold_value(get))
        scale = _finite(lim.scale_value(ps, thr))
        margin = (
            lim.slack(v, thr, scale) if scale and scale > 0 else (math.inf if not lim.broken(v, thr) else -math.inf)
        )
        broken = bool(lim.broken(v, thr))
        when = _finite(metrics.get(lim.when)) if lim.when else None
        out.append(Verdict(lim, v, thr, float(margin), broken, lim.reason(v, thr, ps, when) if broken else ""))
    return out


def check(limits: Sequence[Limit], metrics: Mapping, ps: ParamValues) -> tuple[list[str], float, str]:
    """(reasons of the broken limits in declaration order, smallest margin, its limit's name).

    The margin is NaN and the name empty when no limit applies."""
    verdicts = evaluate(limits, metrics, ps)
    reasons = [v.reason for v in verdicts if v.broken]
    if not verdicts:
        return reasons, float("nan"), ""
    worst = min(verdicts, key=lambda v: v.margin)
    return reasons, worst.margin, worst.limit.name


def binding(limits: Sequence[Limit], metrics: Mapping, ps: ParamValues) -> Verdict | None:
    """The limit with the smallest margin on one run (None when none applies)."""
    verdicts = evaluate(limits, metrics, ps)
    return min(verdicts, key=lambda v: v.margin) if verdicts else None


def batch_margins(
    limits: Sequence[Limit],
    rows: pd.DataFrame | Mapping[str, np.ndarray],
    ps: ParamValues,
    overrides: Mapping[str, np.ndarray] | None = None,
) -> tuple[np.ndarray, list[str]]:
    """Margins of many variants at once (numpy over the rows).

    rows : a DataFrame or a mapping of metric -> (n,) arrays
    overrides : parameter path -> (n,) SI values of the swept parameters (a swept threshold
        moves with its variant)

    Returns (margin (n, n_limits) with NaN where a limit does not apply, names of the limits).
    """
    overrides = dict(overrides or {})
    n = len(rows[next(iter(rows.keys()))]) if not hasattr(rows, "index") else len(rows.index)

    base = _getter(ps)

    def get(path):
        return np.asarray(overrides[path], dtype=float) if path in overrides else base(path)

    cols = []
    for lim in limits:
        if lim.metric in rows:
            v = np.asarray(rows[lim.metric], dtype=float)
        else:
            v = np.full(n, np.nan)
        if not np.any(np.isfinite(v)):  # the limit applies to no row (the other engine mode's): no threshold read
            cols.append(np.full(n, np.nan))
            continue
        thr = np.broadcast_to(np.asarray(lim.threshold_value(get), dtype=float), (n,))
        scale = np.broadcast_to(np.asarray(lim.scale_value(ps, thr), dtype=float), (n,))
        with np.errstate(divide="ignore", invalid="ignore"):
            m = np.where(scale > 0, lim.slack(v, thr, scale), np.where(lim.broken(v, thr), -np.inf, np.inf))
        m = np.where(np.isfinite(v), m, np.nan)
        cols.append(m)
    margins = np.stack(cols, axis=1) if cols else np.zeros((n, 0))
    return margins, [lim.name for lim in limits]


def smallest(margins: np.ndarray, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Per row: the smallest margin and its limit's name (NaN and '' where none applies)."""
    n = margins.shape[0]
    ok = ~np.isnan(margins)
    any_ok = ok.any(axis=1) if margins.shape[1] else np.zeros(n, bool)
    filled = np.where(ok, margins, np.inf)
    idx = np.argmin(filled, axis=1) if margins.shape[1] else np.zeros(n, int)
    best = np.where(any_ok, filled[np.arange(n), idx] if margins.shape[1] else np.nan, np.nan)
    label = np.array([names[i] if a else "" for i, a in zip(idx, any_ok, strict=True)], dtype=object)
    return best, label


def violations(limits: Sequence[Limit], metrics: Mapping, tree: ParamTree, ps: ParamValues) -> list[Values]:
    """Normalised violations (> 0 outside the limit) as jax values: ``size --refine``'s constraint.

    metrics : metric -> traced value (``extrema_metrics(out["extrema"], xp=jax.numpy)``)
    tree : the run's ParamTree (traced sizing parameters: a swept threshold moves with them)
    """
    out = []
    for lim in limits:
        if lim.metric not in metrics:
            continue
        thr = lim.threshold_value(lambda p: tree[p])
        scale = lim.scale(ps) if lim.scale is not None else cast("Values", abs(thr))  # as in scale_value
        out.append(-lim.slack(metrics[lim.metric], thr, scale))
    return out


def extrema_metrics(ext: Mapping, *, hydraulic: bool = True, xp: ModuleType = np) -> dict:
    """The limit metrics of a run from its running extrema (``solver._extrema``), in the units
    their names carry; numpy or jax (``xp``) so that summaries and the refinement read one map."""
    nan = float("nan")

    def g(key, default=nan):
        return ext[key] if key in ext else default

    m = {
        "tracking_max_deg": g("tracking_max"),
        "peak_pressure_bar": g("peak_pressure") / BAR if hydraulic else nan,
        "min_low_pressure_bar": -g("min_low_pressure") / BAR if hydraulic else nan,
        "peak_shaft_power_W": g("peak_shaft_power"),
        "peak_motor_current_A": g("peak_motor_current"),
        "peak_bus_power_W": g("peak_bus_power"),
        "peak_motor_voltage_V": g("peak_motor_voltage"),
    }
    if "engine_droop" in ext:  # governed engine: the droop is the limit, a torque excess is no failure
        m["engine_droop_max_pct"] = ext["engine_droop"]
        m["engine_droop_first_s"] = -g("engine_droop_first", -xp.inf)
    elif "engine_overload" in ext:
        m["engine_torque_margin_Nm"] = -ext["engine_overload"]
        m["engine_overload_first_s"] = -g("engine_overload_first", -xp.inf)
    if "engine_speed_min" in ext:
        m["engine_speed_min_rpm"] = -ext["engine_speed_min"]
    return m


def describe(limits: Sequence[Limit], ps: ParamValues) -> list[dict]:
    """The limits with their thresholds (manifest and report)."""
    out = []
    for lim in limits:
        try:
            thr = float(lim.threshold_value(ps.value))
        except KeyError as exc:
            thr, missing = float("nan"), str(exc)
        else:
            missing = ""
        out.append({
            "name": lim.name,
            "metric": lim.metric,
            "direction": lim.direction,
            "threshold": thr * lim.shown,
            "unit": lim.unit,
            "parameters": list(lim.paths),
            "share": lim.share,
            "inclusive": lim.inclusive,
            "text": (f"{lim.quantity} {'<' if lim.direction == 'max' else '>'}{'' if lim.inclusive else '='} "
                     + (f"{lim.what} " if lim.what else "") + lim._fmt(thr)
                     + (f" ({lim.source(ps)})" if lim.source(ps) else "")),
            **({"missing": missing} if missing else {}),
        })
    return out


# --------------------------------------------------------------------------------- sizing axes
@dataclasses.dataclass(frozen=True)
class SizingAxis:
    """A parameter an architecture is sized by.

    path : the parameter path
    low, high, num : the default grid, from ``low`` to ``high`` times the parameter file's value
    safer : ``"larger"`` or ``"smaller"``: which way of this axis moves away from ``limits``
        (the sweep reports the smallest/largest value that keeps them); None when both ways bind
    limits : names of the limits this axis mainly sizes against
    note : why this axis, for people
    """

    path: str
    low: float = 0.6
    high: float = 1.4
    num: int = 5
    safer: str | None = None
    limits: tuple[str, ...] = ()
    note: str = ""

    def __post_init__(self):
        if self.safer not in (None, "larger", "smaller"):
            raise ValueError(f"SizingAxis {self.path!r}: safer must be 'larger', 'smaller' or None")
