"""Independent tight-tolerance reference solve of effcompare's equations with scipy.

``reference_solve`` integrates the SAME right-hand side as ``effcompare.solver`` (``_system``:
architecture + mechanics + fuel + tracking) with ``scipy.integrate.solve_ivp`` at a tight
tolerance, so the fixed-step ROS2 result can be checked against it. Differences from ``run``:

* adaptive, error-controlled steps (Radau by default, with the exact ``jax.jacfwd`` Jacobian);
* every entry of ``aux["rates"]`` is a quadrature state of the ODE, so the energy integrals come
  out of the solver under the same error control as the state (no trapezoid on a fixed grid);
* the cycle's kinks are honoured: the interval is split at every cycle row (``cycle.time``), at
  every row + 20 ms (``solver.TABLE_RATE_WINDOW``: the kinks of the acceleration and the set
  point's rate, ``solver.table_rate``) and, where the architecture differentiates its command
  over ``control.rate_window`` w (``solver.command_rate``), at every row + w as well (the command
  rate's kinks), and the solver restarts at each (``pieces``). Inside a piece that lies in
  segment k the right-hand side sees the cycle with its rows after k+1 moved onto segment k's
  lines, so the piecewise-constant rate (the command rate without a window) keeps segment k's value up to and
  including the right end of the piece (the full cycle would switch to segment k+1 exactly at
  t_{k+1}, where Radau's last stage sits). Up to the piece's end every input is the full cycle's
  (the command rate looks back, never ahead), so the problem is identical, piece by piece.

Also here: ``truncate_cycle`` (the first part of a cycle, as a Cycle both solvers can run).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
import warnings
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from scipy.integrate import solve_ivp

from effcompare.solver import (
    TABLE_RATE_WINDOW,
    CycleArrays,
    _system,
    inputs_at,
    jit,
    model_initial_state,
    model_state_scale,
)

_COLUMNS = ("articulation_cmd", "speed", "engine_speed", "base_torque", "tire_friction")


def truncate_cycle(cycle, t_end: float):
    """The first ``t_end`` seconds of ``cycle`` (time relative to its first row).

    Rows before ``t_end`` are kept and a last row is linearly interpolated at ``t_end`` (the
    cycle's own interpolation rule), so the truncated cycle is the original one on [0, t_end].
    """
    t_rel = cycle.time - cycle.time[0]
    if not 0.0 < t_end <= t_rel[-1] + 1e-12:
        raise ValueError(f"t_end {t_end} s is outside the cycle (duration {t_rel[-1]} s)")
    tol = 1e-9
    keep = t_rel < t_end - tol
    if np.any(np.abs(t_rel - t_end) <= tol):  # t_end is a row: keep it as it is
        keep = t_rel <= t_end + tol
        cut = {c: getattr(cycle, c)[keep] for c in _COLUMNS}
        new_time = cycle.time[keep]
    else:
        t_abs = cycle.time[0] + t_end
        cut = {c: np.append(getattr(cycle, c)[keep], np.interp(t_abs, cycle.time, getattr(cycle, c))) for c in _COLUMNS}
        new_time = np.append(cycle.time[keep], t_abs)
    return dataclasses.replace(
        cycle,
        name=f"{cycle.name}[0-{t_end:g}s]",
        time=new_time,
        path=None,
        sha256="",
        **cut,
    )


def _piece(cyc: CycleArrays, k: int) -> CycleArrays:
    """``cyc`` with its rows after k+1 moved onto segment k's lines: the cycle as the right-hand
    side sees it inside segment k (the same shape for every k: one compiled program)."""
    t = np.asarray(cyc.time)
    if k + 2 >= t.size:
        return cyc
    dt = t[k + 2:] - t[k + 1]

    def extend(leaf):
        if (np.ndim(leaf) != 1 or np.shape(leaf) != t.shape or leaf is cyc.time
                or not np.issubdtype(np.asarray(leaf).dtype, np.floating)):  # the row lookup's bins: times only
            return leaf
        a = np.asarray(leaf)
        slope = (a[k + 1] - a[k]) / (t[k + 1] - t[k])
        return jnp.asarray(np.concatenate([a[: k + 2], a[k + 1] + slope * dt]))

    return jax.tree_util.tree_map(extend, cyc)


def rate_window(params) -> float | None:
    """The architecture's command-rate window [s] (``control.rate_window``), or None."""
    return float(params["control.rate_window"]) if "control.rate_window" in params else None


def pieces(cyc: CycleArrays, window: float | None = None, merge: float = 1e-9) -> list[tuple[float, float, int]]:
    """(start, end, segment) of every piece between the inputs' kinks: the cycle rows, every row +
    ``TABLE_RATE_WINDOW`` and, with a command-rate ``window``, every row + ``window`` (a point
    within ``merge`` of a row, or of another kink, is that point)."""
    t = np.asarray(cyc.time, dtype=float)
    duration = float(cyc.duration)
    rows = t[t <= duration + merge]
    pts = rows
    for w in sorted({TABLE_RATE_WINDOW, *([window] if window else [])}):
        extra = rows + w
        extra = extra[(extra < duration - merge)]
        extra = extra[np.min(np.abs(extra[:, None] - pts[None, :]), axis=1) > merge] if extra.size else extra
        pts = np.unique(np.concatenate([pts, extra]))
    out = []
    for a, b in zip(pts[:-1], pts[1:], strict=True):
        k = int(np.clip(np.searchsorted(t, 0.5 * (a + b), side="right") - 1, 0, t.size - 2))
        out.append((float(a), float(b), k))
    return out


def _default_integral_scales(keys, rates0: Mapping[str, float], duration: float) -> dict:
    """Typical magnitude of each integral, for its absolute tolerance.

    Energies [J]: duration x max(|shaft power at t=0|, 1 W) (a steering system's standby power
    is within a decade or two of its working power); fuel [kg]: duration x the machine's fuel
    rate at t=0 (the engine's own friction, never zero); tracking_sq [rad^2 s]: duration x
    (1 deg)^2. Relative tolerance governs once an integral has grown; this only sets the floor.
    """
    p_typ = max(abs(float(rates0.get("shaft", 0.0))), 1.0)
    fuel_typ = max(abs(float(rates0.get("fuel_machine", 0.0))), abs(float(rates0.get("fuel_steering", 0.0))), 1e-6)
    out = {}
    for k in keys:
        if k.startswith("fuel"):
            out[k] = duration * fuel_typ
        elif k == "tracking_sq":
            out[k] = duration * math.radians(1.0) ** 2
        else:
            out[k] = duration * p_typ
    return out


def _functions(arch, mech, n: int, params, cyc: CycleArrays):
    """(rhs, jac, signals, keys): the jitted right-hand side of the state and its energy
    integrals and its Jacobian, as functions of (state, t, cycle arrays), and the rates and
    stored energy at a state, of (state, t, params, cycle arrays).

    The right-hand side and the Jacobian, which the solver calls tens of thousands of times per
    cycle, hold ``params`` as constants: XLA folds the work that depends on the parameters alone,
    about a third less time per call than with the parameters as arguments (the values are the
    same to rounding). They are compiled once per
    parameter set and model in a process (``_constant_params``), so that the solves of one design
    (two tolerances, say) compile once. ``t`` is passed as a float64 scalar every time (scipy
    hands over Python and numpy floats: two argument types, two compiles)."""
    keys = tuple(jax.eval_shape(lambda y, t: _system(arch, mech, params, cyc)(y, t),
                                jnp.zeros(n), jnp.asarray(0.0))[1]["rates"])
    rhs, jac = _constant_params(arch, mech, n, keys, params)
    return rhs, jac, _jitted(arch, mech, n, keys)[2], keys


# id(params) -> (params, model key, rhs, jac); params is kept so that its id stays its own
_CONSTANT_PARAMS: dict = {}


def _constant_params(arch, mech, n: int, keys: tuple[str, ...], params):
    model = (arch, mech, n, keys)
    hit = _CONSTANT_PARAMS.get(id(params))
    if hit is not None and hit[0] is params and hit[1] == model:
        return hit[2], hit[3]
    rhs, jac, _ = _model(*model)
    fns = (jit(lambda z, t, cyc_: rhs(z, t, params, cyc_)), jit(lambda z, t, cyc_: jac(z, t, params, cyc_)))
    while len(_CONSTANT_PARAMS) >= 4:  # the oldest go
        _CONSTANT_PARAMS.pop(next(iter(_CONSTANT_PARAMS)))
    _CONSTANT_PARAMS[id(params)] = (params, model, *fns)
    return fns


def _model(arch, mech, n: int, keys: tuple[str, ...]):
    """(rhs, jac, signals) of (state, t, params, cycle arrays), not jitted."""
    m = len(keys)

    def full(y, t, p, cyc_):
        return _system(arch, mech, p, cyc_)(y, t)

    def rhs(z, t, p, cyc_):
        dy, aux = full(z[:n], t, p, cyc_)
        return jnp.concatenate([dy, jnp.stack([aux["rates"][k] for k in keys])])

    def jac(z, t, p, cyc_):
        jy = jax.jacfwd(lambda y: rhs(jnp.concatenate([y, z[n:]]), t, p, cyc_))(z[:n])  # (n+m, n)
        return jnp.concatenate([jy, jnp.zeros((n + m, m), jy.dtype)], axis=1)

    def signals(y, t, p, cyc_):
        _, aux = full(y, t, p, cyc_)
        return aux["rates"], aux["signals"]["stored_energy_J"]

    return rhs, jac, signals


@functools.lru_cache(maxsize=8)
def _jitted(arch, mech, n: int, keys: tuple[str, ...]):
    """``_model``'s functions jitted, with the parameters as an argument."""
    return tuple(jit(f) for f in _model(arch, mech, n, keys))


def reference_solve(
    arch,
    mech,
    params,
    cycle,
    t_end: float | None = None,
    rtol: float = 1e-8,
    atol_scale: float = 1e-8,
    method: str = "Radau",
    sample_times=None,
    integral_scale: Mapping[str, float] | None = None,
    first_step: float | None = 1e-6,
) -> dict:
    """Solve ``cycle`` (or its first ``t_end`` s) with ``scipy.integrate.solve_ivp``.

    Tolerances: ``rtol`` for every component; absolute tolerance ``atol_scale`` x the state's
    scale (``arch.state_scale + mech.state_scale``: pressures 1e7 Pa, ...) for the state and
    ``atol_scale`` x a typical magnitude for each integral (``integral_scale`` overrides the
    defaults of ``_default_integral_scales``). ``sample_times`` [s, from the cycle start]: where
    to report the articulation (the solver's dense output). ``first_step`` at each restart
    (None: scipy's own guess, which costs an extra evaluation per piece).

    Returns numpy values, with ``run``'s keys where they mean the same: ``integrals`` (dict,
    the keys of ``aux["rates"]``), ``stored_start``, ``stored_end``, ``final_state``,
    ``duration``, plus ``final_articulation_deg``, ``sample_times``, ``articulation_deg`` (at
    ``sample_times``), and ``stats`` (pieces, nfev, njev, nlu, wall_s).
    """
    started = time.perf_counter()
    if t_end is not None:
        cycle = truncate_cycle(cycle, t_end)
    cyc = CycleArrays.from_cycle(cycle)
    tgrid = np.asarray(cyc.time)
    duration = float(tgrid[-1])
    na = len(arch.state_names)

    # initial state exactly as simulate() builds it
    inp0 = inputs_at(cyc, jnp.asarray(0.0), params, mech)
    y0 = np.asarray(model_initial_state(arch, mech, params, inp0), dtype=float)
    n = y0.shape[0]

    rhs_j, jac_j, signals, keys = _functions(arch, mech, n, params, cyc)
    m = len(keys)

    rates0, stored_start = signals(y0, np.float64(0.0), params, cyc)
    scales = _default_integral_scales(keys, {k: float(v) for k, v in rates0.items()}, duration)
    if integral_scale:
        scales.update(integral_scale)
    state_scale = np.asarray(model_state_scale(arch, mech), dtype=float)
    atol = atol_scale * np.concatenate([state_scale, [scales[k] for k in keys]])

    samples = np.asarray([] if sample_times is None else sample_times, dtype=float)
    if samples.size and (samples.min() < -1e-9 or samples.max() > duration + 1e-9):
        raise ValueError("sample_times must lie within the (truncated) cycle")
    samples = np.clip(samples, 0.0, duration)
    split = pieces(cyc, rate_window(params))
    starts = np.asarray([a for a, _, _ in split])
    # sample s belongs to the piece j with start_j <= s < start_j+1 (the last piece also takes s = T)
    owner = np.clip(np.searchsorted(starts, samples, side="right") - 1, 0, len(split) - 1)
    phi_samples = np.full(samples.shape, np.nan)

    implicit = method in ("Radau", "BDF", "LSODA")
    z = np.concatenate([y0, np.zeros(m)])
    nfev = njev = nlu = 0
    pc, seg = None, None
    for j, (ta, tb, k) in enumerate(split):
        if k != seg:
            pc, seg = _piece(cyc, k), k
        fun = lambda t, zz, pc=pc: np.asarray(rhs_j(zz, np.float64(t), pc))  # noqa: E731
        kw = {}
        if implicit:
            kw["jac"] = lambda t, zz, pc=pc: np.asarray(jac_j(zz, np.float64(t), pc))
        if first_step is not None:
            kw["first_step"] = min(first_step, tb - ta)
        idx = np.nonzero(owner == j)[0]
        # the piece's end is always the last output point: it is the next piece's start
        t_eval = np.unique(np.append(np.clip(samples[idx], ta, tb), tb))
        with warnings.catch_warnings():
            # a warning from the solver must fail the test that uses it, not pass silently
            warnings.simplefilter("error")
            sol = solve_ivp(fun, (ta, tb), z, method=method, rtol=rtol, atol=atol, t_eval=t_eval, **kw)
        if not sol.success:
            raise RuntimeError(f"{method} failed in piece {j} [{ta}, {tb}] s: {sol.message}")
        if sol.t[-1] != tb:
            raise RuntimeError(f"{method} stopped at t = {sol.t[-1]} s in piece {j} (end {tb} s)")
        phi_samples[idx] = sol.y[na, np.searchsorted(t_eval, np.clip(samples[idx], ta, tb))]
        z = sol.y[:, -1]
        nfev += sol.nfev
        njev += sol.njev
        nlu += sol.nlu

    y_end = z[:n]
    _, stored_end = signals(y_end, np.float64(duration), params, cyc)
    return {
        "integrals": {k: float(z[n + i]) for i, k in enumerate(keys)},
        "stored_start": float(stored_start),
        "stored_end": float(stored_end),
        "final_state": y_end,
        "duration": duration,
        "final_articulation_deg": math.degrees(float(y_end[na])),
        "sample_times": samples,
        "articulation_deg": np.degrees(phi_samples),
        "stats": {
            "method": method,
            "rtol": rtol,
            "pieces": len(split),
            "nfev": int(nfev),
            "njev": int(njev),
            "nlu": int(nlu),
            "wall_s": time.perf_counter() - started,
        },
    }
