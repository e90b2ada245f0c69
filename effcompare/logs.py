"""Measured logs (a CAN or data-logger export) as duty cycles.

A recorded log is read through a small mapping file (TOML) that says which of its columns is
what, in which unit, and how raw sensor counts scale; it is resampled onto a regular grid and
becomes a :class:`~effcompare.cycle_data.Cycle`, validated exactly as a native cycle file is (the
same bounds, mechanics choice and header rules), so ``-c`` takes it wherever a cycle goes:

    effcompare simulate -a dc_pump -c site_a.toml               # the mapping's `log` key names the log
    effcompare simulate -a dc_pump -c run_0412.csv::site_a.toml # one mapping, several logs

Mapping file (paths relative to the mapping file; units are any the tool knows, e.g. ``ms``,
``s``, ``deg``, ``rad``, ``km/h``, ``m/s``, ``rpm``, ``N*m``)::

    log = "run_0412.csv"          # the log (optional when given as LOG::MAPPING)
    name = "site_a_loading"       # the cycle's name (default: the log's file name)
    source = "CAN export, machine 17, site A, 2024-04-12 (who recorded it, how)"   # required
    mechanics = "switching"       # optional, as the cycle files' header (default: chosen from the speeds)
    resample_interval = "10 ms"   # the regular grid (default 10 ms)
    max_gap = "100 ms"            # a longer step between two samples of a column is an error (default 100 ms)
    delimiter = ","               # optional: "," (default) or ";" or "\\t"
    start = "2 s"                 # optional: trim, in the log's own time (after scale/offset)
    end = "62 s"
    filter_hz = 2.0               # optional: low-pass the command and speeds at this cut-off (default: none)

    [columns.time_s]              # one table per cycle column (the cycle file's column names)
    column = "t_ms"               # the log's column header
    unit = "ms"
    [columns.articulation_cmd_deg]
    column = "ART_ANGLE_RAW"      # a sensor's raw counts:
    unit = "deg"                  #   value [unit] = raw * scale + offset
    scale = 0.01
    offset = -40.0
    [columns.speed_kmh]
    column = "VehSpd"
    unit = "km/h"
    [columns.engine_speed_rpm]
    column = "EngSpd"
    unit = "rpm"
    [columns.engine_base_torque_Nm]   # optional, as tire_friction
    constant = 0.0                    # a column the log lacks: a constant, in `unit`
    unit = "N*m"

Required: ``time_s``, ``articulation_cmd_deg``, ``speed_kmh``, ``engine_speed_rpm``. The measured
articulation angle stands for the command (the operator's intent is not logged): a simulation
follows what the machine did. Empty cells are missing samples: each column is interpolated
(linearly) from its own samples, so signals logged at different rates are fine, and its gaps
are checked against ``max_gap``. The grid runs from the latest first sample to the earliest last
sample of all mapped columns, every ``resample_interval``; the cycle's time starts at 0.

``filter_hz`` (a number in Hz, or a frequency such as ``"2 Hz"``; off by default: a log is the
user's data) low-passes the mapped ``articulation_cmd_deg``, ``speed_kmh`` and
``engine_speed_rpm`` columns (the columns that drive the simulation's dynamics; the base torque
and the tire friction stay as logged): a Butterworth filter of order :data:`FILTER_ORDER` run
forward and backward (``scipy.signal.sosfiltfilt``), so zero-phase: the filtered command is not
delayed against the columns left as logged, which a causal filter would do (a log is analysed
after the fact, so the filter may look ahead). It runs on a regular grid at the finer of
``resample_interval`` and the log's median sample interval, and the result is interpolated onto
the resample grid; values the filter's ringing takes past a column's bounds are clipped to them.
The cut-off must lie below half the filter grid's rate. Sensor noise makes every sample a corner
that the adaptive steps resolve (docs/bounded-work.md: a 100 Hz log takes 3 times the CPU time
it takes filtered at 2 Hz); a cut-off above the frequencies of the machine's own motion (the
built-in cycles' steering ramps last a second or more: an assumption to check on a log's
spectrum) removes that cost and leaves the cycle's energy (measured: within 0.04 % of the
noise-free log's shaft energy, where the raw log's steering fuel is 26 % off). The cycle's header (and so the manifest's
``cycles``) states the filter in ``filtered``.

Every problem is an :class:`~effcompare.errors.InputError` of one sentence naming the file, the
column and the value: a missing mapping key or log column, a value that is not a number,
time that does not increase, a gap longer than ``max_gap``, a value outside the cycle bounds
(:data:`effcompare.cycles.BOUNDS`).
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from pathlib import Path

import numpy as np

from .bounds import check_cycle_size, check_file_import
from .cycle_data import BOUNDS, MECHANICS, OPTIONAL, REQUIRED, Cycle, build_cycle
from .errors import InputError, path_error
from .tables import Table, parse_table
from .units import parse_unit, parse_value, registry

TARGET_UNITS = {
    "time_s": "s",
    "articulation_cmd_deg": "deg",
    "speed_kmh": "km/h",
    "engine_speed_rpm": "rpm",
    "engine_base_torque_Nm": "N*m",
    "tire_friction": "1",
}
DEFAULT_INTERVAL = 0.01  # [s]
DEFAULT_MAX_GAP = 0.1  # [s]
FILTERED = ("articulation_cmd_deg", "speed_kmh", "engine_speed_rpm")  # the columns filter_hz applies to
FILTER_ORDER = 2  # Butterworth order of one pass; sosfiltfilt's two passes give 4 (-24 dB/octave) and zero phase
MAPPING_KEYS = {
    "log",
    "name",
    "source",
    "mechanics",
    "resample_interval",
    "max_gap",
    "delimiter",
    "start",
    "end",
    "filter_hz",
    "columns",
}
COLUMN_KEYS = {"column", "unit", "scale", "offset", "constant"}


def _finite(v: int | float) -> bool:
    """A finite float (a TOML integer too large for a float is not)."""
    try:
        return math.isfinite(float(v))
    except OverflowError:
        return False


def _read_mapping(path: Path) -> dict:
    where = str(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise InputError("log mapping file does not exist", file=where) from None
    except IsADirectoryError:
        raise InputError("is a folder, not a log mapping file", file=where) from None
    except UnicodeDecodeError:
        raise InputError("is not a UTF-8 text (TOML) file", file=where) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"is not valid TOML ({exc})", file=where) from None
    except (OSError, ValueError) as exc:
        raise (path_error(exc, where, "log mapping file") if isinstance(exc, OSError)
               else InputError("is not a file name (it holds a NUL byte)", file=where)) from None
    unknown = sorted(set(data) - MAPPING_KEYS)
    if unknown:
        raise InputError(
            f"key '{unknown[0]}' is not a log mapping key (allowed: {', '.join(sorted(MAPPING_KEYS))})",
            file=where,
            key=unknown[0],
        )
    return data


def _seconds(data: dict, key: str, default: float, where: str) -> float:
    if key not in data:
        return default
    raw = data[key]
    if isinstance(raw, bool) or not isinstance(raw, (int, float, str)):
        raise InputError(f"key '{key}': value {raw!r} is not a time such as \"10 ms\"", file=where, key=key)
    return parse_value(str(raw), "s", where=where, key=key)


def _linear_unit(unit: str, target: str, where: str, key: str) -> tuple[float, float]:
    """(factor, offset) with value_target = factor * value_unit + offset; checks the dimension."""
    ureg = registry()
    u = parse_unit(unit, where=where, key=key)
    t = parse_unit(target, where=where, key=key)
    if ureg.Quantity(1.0, u).dimensionality != ureg.Quantity(1.0, t).dimensionality:
        raise InputError(
            f"key '{key}': unit '{unit}' does not fit this column (expected a unit like '{target}')",
            file=where,
            key=key,
        )
    zero = ureg.Quantity(0.0, u).to(t).magnitude
    one = ureg.Quantity(1.0, u).to(t).magnitude
    return float(one - zero), float(zero)


def _read_log(path: Path, delimiter: str, columns: list[str]) -> tuple[Table, bytes]:
    """The log's table (the values of ``columns``, the log's names of the mapped columns) and its bytes."""
    where = str(path)
    try:
        if path.is_file():
            check_file_import(path.stat().st_size, where, log=True)
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError("log file does not exist", file=where) from None
    except IsADirectoryError:
        raise InputError("is a folder, not a log file", file=where) from None
    except (OSError, ValueError) as exc:
        raise (path_error(exc, where, "log file") if isinstance(exc, OSError)
               else InputError("is not a file name (it holds a NUL byte)", file=where)) from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("is not a UTF-8 text (CSV) file", file=where) from None
    table = parse_table(text, where, columns=columns, delimiter=delimiter,
                        no_rows="has no rows (expected a header row naming the logged signals)")
    return table, raw


def load_log(mapping: str | Path, log: str | Path | None = None) -> Cycle:
    """A measured log as a cycle: ``mapping`` the mapping file, ``log`` the log (default: its ``log`` key)."""
    mpath = Path(mapping)
    mwhere = str(mpath)
    m = _read_mapping(mpath)
    if log is None:
        if "log" not in m:
            raise InputError(
                "key 'log' is missing: name the log file in the mapping (log = \"run.csv\") or give "
                "LOG.csv::MAPPING.toml",
                file=mwhere,
                key="log",
            )
        lpath = mpath.parent / str(m["log"])
    else:
        lpath = Path(log)
    lwhere = str(lpath)
    if "source" not in m:
        raise InputError(
            "key 'source' is missing (say where the log comes from: machine, site, date, who)",
            file=mwhere,
            key="source",
        )
    mech = m.get("mechanics")
    if mech is not None and mech not in MECHANICS:
        raise InputError(
            f"key 'mechanics': value '{mech}' is not one of {', '.join(MECHANICS)}", file=mwhere, key="mechanics"
        )
    dt = _seconds(m, "resample_interval", DEFAULT_INTERVAL, mwhere)
    max_gap = _seconds(m, "max_gap", DEFAULT_MAX_GAP, mwhere)
    if not dt > 0:
        raise InputError(
            f"key 'resample_interval': value {dt:g} s is not allowed, it must be > 0",
            file=mwhere,
            key="resample_interval",
        )
    if not max_gap > 0:
        raise InputError(
            f"key 'max_gap': value {max_gap:g} s is not allowed, it must be > 0", file=mwhere, key="max_gap"
        )
    delimiter = {"\\t": "\t", "tab": "\t"}.get(str(m.get("delimiter", ",")), str(m.get("delimiter", ",")))
    if len(delimiter) != 1:
        raise InputError(
            f"key 'delimiter': value {m['delimiter']!r} is not one character", file=mwhere, key="delimiter"
        )
    cutoff = _cutoff(m, mwhere)
    cols = m.get("columns")
    if not isinstance(cols, dict):
        raise InputError(
            "table 'columns' is missing (one [columns.time_s] etc. per cycle column)", file=mwhere, key="columns"
        )
    for target in cols:
        if target not in TARGET_UNITS:
            raise InputError(
                f"key 'columns.{target}' is not a cycle column (allowed: {', '.join(TARGET_UNITS)})",
                file=mwhere,
                key=f"columns.{target}",
            )
    for req in REQUIRED:
        if req not in cols:
            raise InputError(
                f"key 'columns.{req}' is missing (required: {', '.join(f'columns.{r}' for r in REQUIRED)})",
                file=mwhere,
                key=f"columns.{req}",
            )
    if "constant" in cols["time_s"]:
        raise InputError(
            "key 'columns.time_s.constant': time must come from a log column", file=mwhere, key="columns.time_s"
        )

    logged = [str(c["column"]) for c in cols.values() if isinstance(c, dict) and "column" in c]
    table, raw_log = _read_log(lpath, delimiter, logged)
    header = table.names

    # ---- each mapped column: (times, values in the cycle column's unit), its log name
    def spec(target):
        c = cols[target]
        key = f"columns.{target}"
        if not isinstance(c, dict):
            raise InputError(f"key '{key}': expected a table with column and unit, got {c!r}", file=mwhere, key=key)
        bad = sorted(set(c) - COLUMN_KEYS)
        if bad:
            raise InputError(
                f"key '{key}.{bad[0]}' is not allowed (allowed: {', '.join(sorted(COLUMN_KEYS))})", file=mwhere, key=key
            )
        if "unit" not in c:
            raise InputError(
                f"key '{key}.unit' is missing (the unit of the column, after scale and offset)", file=mwhere, key=key
            )
        if ("column" in c) == ("constant" in c):
            raise InputError(
                f"key '{key}': give either 'column' (the log's column) or 'constant'", file=mwhere, key=key
            )
        nums = {}
        for k in ("scale", "offset", "constant"):
            if k in c:
                v = c[k]
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v):
                    raise InputError(
                        f"key '{key}.{k}': value {v!r} is not a finite number", file=mwhere, key=f"{key}.{k}"
                    )
                nums[k] = float(v)
        factor, off = _linear_unit(str(c["unit"]), TARGET_UNITS[target], mwhere, f"{key}.unit")
        return c, nums, factor, off

    def column(target):
        c, nums, factor, off = spec(target)
        name = str(c["column"])
        if name not in header:
            raise InputError(
                f"column '{name}' (mapped to {target} in {mwhere}) is missing; the log has columns {', '.join(header)}",
                file=lwhere,
                key=name,
            )
        table.numbers(name, empty_ok=True)  # every cell a finite number or empty (a missing sample)
        present = ~table.empty[name]
        rowno = np.nonzero(present)[0] + 1  # data rows, counted from 1
        raw = table.values[name][present]
        with np.errstate(over="ignore", invalid="ignore"):  # checked just below, in one sentence
            value = (raw * nums.get("scale", 1.0) + nums.get("offset", 0.0)) * factor + off
        blown = np.nonzero(~np.isfinite(value))[0]
        if blown.size:
            k = int(blown[0])
            raise InputError(f"column '{name}', data row {rowno[k]}: value {raw[k]:g} is not finite after scale and "
                             f"offset (set in {mwhere})", file=lwhere, key=name)
        return name, rowno, raw, value

    tname, trows, t_raw, t_all = column("time_s")
    if t_all.size < 2:
        raise InputError(f"column '{tname}' has fewer than two time values", file=lwhere, key=tname)
    back = np.nonzero(np.diff(t_all) <= 0)[0]
    if back.size:
        k = int(back[0])
        raise InputError(
            f"column '{tname}' (time): value {t_raw[k + 1]:.15g} at data row {trows[k + 1]} does not increase after "
            f"{t_raw[k]:.15g} at data row {trows[k]} (time must be strictly increasing)",
            file=lwhere,
            key=tname,
        )
    time_of_row = np.full(table.rows + 1, np.nan)  # by data row (from 1); NaN where the time is empty
    time_of_row[trows] = t_all

    series: dict[str, tuple[np.ndarray, np.ndarray] | float] = {}
    for target in [*REQUIRED[1:], *OPTIONAL]:
        if target not in cols:
            continue
        c, nums, factor, off = spec(target)
        if "constant" in c:
            series[target] = nums["constant"] * factor + off
            _check_bounds(target, np.asarray([series[target]]), None, f"columns.{target}.constant", mwhere, None)
            continue
        name, rno, raw, value = column(target)
        tt = time_of_row[rno]
        keep = ~np.isnan(tt)
        if not keep.all():
            r = int(rno[~keep][0])
            raise InputError(
                f"column '{tname}' (time), data row {r}: the time is empty where '{name}' has a value",
                file=lwhere,
                key=tname,
            )
        if value.size < 2:
            raise InputError(f"column '{name}' (mapped to {target}) has fewer than two values", file=lwhere, key=name)
        _check_bounds(target, value, raw, name, lwhere, rno)
        series[target] = (tt, value)

    # trim, gaps, common span
    t_start = _seconds(m, "start", -math.inf, mwhere)
    t_end = _seconds(m, "end", math.inf, mwhere)
    spans = [(t_all[0], t_all[-1])] + [(s[0][0], s[0][-1]) for s in series.values() if isinstance(s, tuple)]
    lo = max(max(a for a, _ in spans), t_start)
    hi = min(min(b for _, b in spans), t_end)
    for target, s in series.items():
        if not isinstance(s, tuple):
            continue
        tt = s[0]
        inside = np.nonzero((tt[1:] > lo) & (tt[:-1] < hi))[0]
        steps = tt[1:][inside] - tt[:-1][inside]
        if steps.size and steps.max() > max_gap * (1 + 1e-9):
            k = int(inside[int(np.argmax(steps))])
            name = str(cols[target]["column"])
            raise InputError(
                f"column '{name}' (mapped to {target}): no sample between t = {tt[k]:.6g} s and {tt[k + 1]:.6g} s, a "
                "gap of "
                f"{tt[k + 1] - tt[k]:.4g} s is longer than max_gap {max_gap:.4g} s (set in {mwhere})",
                file=lwhere,
                key=name,
            )
    if not hi - lo >= dt:
        raise InputError(
            f"the mapped columns overlap only from t = {lo:.6g} s to {hi:.6g} s, shorter than one resample interval "
            f"({dt:g} s)",
            file=lwhere,
        )
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # a tiny interval: rows beyond any bound
        rows_needed = np.float64(hi - lo) / np.float64(dt)
    check_cycle_size(float(hi - lo), int(min(float(rows_needed), 2.0**62)) + 1, lwhere, log=True)  # before the grid
    n = int(math.floor((hi - lo) / dt + 1e-9)) + 1
    grid = lo + np.arange(n) * dt

    out = {"time_s": grid - grid[0]}
    for target in [*REQUIRED[1:], *OPTIONAL]:
        if target not in series:
            continue
        s = series[target]
        out[target] = np.full(n, s) if not isinstance(s, tuple) else np.interp(grid, s[0], s[1])
    filtered = None
    if cutoff is not None:
        filtered = _low_pass(out, series, grid, dt, cutoff, float(np.median(np.diff(t_all))), mwhere)

    msha = hashlib.sha256(mpath.read_bytes()).hexdigest()
    lsha = hashlib.sha256(raw_log).hexdigest()
    name = str(m.get("name", lpath.stem))
    head = {
        "name": name,
        "source": str(m["source"]),
        **({"mechanics": mech} if mech else {}),
        "imported_from": (
            f"log {lpath.resolve()} (sha256 {lsha}) via mapping {mpath.resolve()} (sha256 {msha}), "
            f"resampled every {dt * 1e3:g} ms from t = {lo:.6g} s to {grid[-1]:.6g} s of the log"
        ),
        **({"filtered": filtered} if filtered else {}),
    }
    head = {k: " ".join(str(v).splitlines()).strip() for k, v in head.items()}
    return build_cycle(head, out, where=f"{lwhere} (imported through {mwhere})", path=lpath, sha256=lsha)


def _cutoff(m: dict, where: str) -> float | None:
    """The mapping's ``filter_hz`` in Hz (None when absent); InputError unless a finite frequency > 0."""
    if "filter_hz" not in m:
        return None
    raw = m["filter_hz"]
    if isinstance(raw, bool) or not isinstance(raw, (int, float, str)):
        raise InputError(f"key 'filter_hz': value {raw!r} is not a frequency such as 2.0 or \"2 Hz\"", file=where,
                         key="filter_hz")
    hz = parse_value(raw, "Hz", where=where, key="filter_hz") if isinstance(raw, str) else raw
    if not (_finite(hz) and float(hz) > 0):
        raise InputError(f"key 'filter_hz': value {raw!r} is not allowed, it must be a finite frequency > 0 Hz",
                         file=where, key="filter_hz")
    return float(hz)


def _low_pass(out: dict, series: dict, grid: np.ndarray, dt: float, cutoff: float, log_dt: float,
              where: str) -> str | None:
    """Low-pass the :data:`FILTERED` columns of ``out`` (on ``grid``, ``dt`` apart) in place: each
    column's samples (``series``) on a grid at the finer of ``dt`` and ``log_dt``, filtered there
    (zero-phase Butterworth, ``sosfiltfilt``) and interpolated onto ``grid``. Returns the sentence
    the cycle's header keeps, None when no column is filtered (all constants)."""
    from scipy.signal import butter, sosfiltfilt

    targets = [t for t in FILTERED if isinstance(series.get(t), tuple)]
    if not targets:
        return None
    fine = min(dt, log_dt) if log_dt > 0 else dt
    steps = max(1, int(math.ceil(dt / fine - 1e-9)))  # the filter grid divides the resample interval
    fine = dt / steps
    nyquist = 0.5 / fine
    if not cutoff < nyquist:
        raise InputError(f"key 'filter_hz': value {cutoff:g} Hz is not allowed, it must be below {nyquist:g} Hz (half "
                         f"the rate of the {fine * 1e3:g} ms grid it filters on)", file=where, key="filter_hz")
    fgrid = grid[0] + np.arange((grid.size - 1) * steps + 1) * fine
    sos = butter(FILTER_ORDER, cutoff, btype="low", output="sos", fs=1.0 / fine)
    pad = 3 * (2 * len(sos) + 1)  # sosfiltfilt's default padding: the signal must be longer
    if fgrid.size <= pad:
        raise InputError(f"key 'filter_hz': the cycle has {fgrid.size} samples on the {fine * 1e3:g} ms filter grid, "
                         f"too few to filter (more than {pad} needed): give a longer log or no filter_hz", file=where,
                         key="filter_hz")
    for target in targets:
        t, v = series[target]
        y = sosfiltfilt(sos, np.interp(fgrid, t, v))
        lo, hi = BOUNDS[target]
        out[target] = np.clip(y[::steps] if steps > 1 else y, lo, hi)
    return (f"{', '.join(targets)} low-pass filtered at {cutoff:g} Hz (Butterworth of order {FILTER_ORDER} forward "
            f"and backward, scipy.signal.sosfiltfilt: zero phase) on a {fine * 1e3:g} ms grid, clipped to the "
            "columns' bounds")


def _check_bounds(target, value, raw, name, where, rows):
    if target not in BOUNDS:
        return
    lo, hi = BOUNDS[target]
    bad = np.nonzero((value < lo) | (value > hi))[0]
    if not bad.size:
        return
    k = int(bad[0])
    unit = TARGET_UNITS[target]
    at = f" at data row {int(rows[k])}" if rows is not None else ""
    rawtxt = f" (raw {raw[k]:g})" if raw is not None and raw[k] != value[k] else ""
    raise InputError(
        f"column '{name}' (mapped to {target}): value {value[k]:g} {unit}{rawtxt}{at} is outside the allowed range "
        f"{lo:g} to {hi:g} {unit}",
        file=where,
        key=name,
    )
