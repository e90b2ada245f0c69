"""A run folder's files read into plain data, checked against the results contract.

``load_run`` reads a compare or simulate folder (``manifest.json``, ``summary.csv``, ``mix.csv``
and ``timeseries/<architecture>__<cycle>.csv``) into a :class:`RunData`; ``load_sweep`` a sizing
folder (``manifest.json`` and ``sweep.csv``) into a :class:`SweepData`; ``load_study`` a study
folder (``study.csv``, ``sensitivity.csv``, ``summary.csv``, ``mix.csv``, ``standby.csv`` and
``manifest.json``) into a :class:`StudyData`. A file that does not fit raises InputError with one
sentence; an optional file that cannot be used is named in ``RunData.problems`` instead. Reading
is all this module does: it imports neither matplotlib nor the simulation, and the report's
figures and documents (figures.py, document.py, sweep.py, study.py) are drawn from what it returns.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..columns import NUMERIC_COLUMNS, REQUIRED_COLUMNS, STATUSES, TEXT_COLUMNS
from ..errors import InputError
from ..names import file_name

# one row of summary.csv as a dict (column -> value)
Row = dict[str, Any]

# manifest keys that must have this JSON type when present
_MANIFEST_TYPES = {
    "command_line": (list, "a list of strings"),
    "platform": (dict, "an object"),
    "solver": (dict, "an object"),
    "cycles": (dict, "an object (cycle name -> description)"),
    "inputs_sha256": (dict, "an object (path -> hash)"),
    "parameters_si": (dict, "an object (architecture -> parameters)"),
    "limitations": (list, "a list of strings"),
    "notes": (list, "a list of strings"),
}


@dataclasses.dataclass(eq=False)
class RunData:
    """The files of one run folder, checked against the results contract.

    ``summary`` and ``mix`` are the checked tables; ``rows0`` holds each (architecture, cycle)
    pair's row of the comparison (variant 0, the lowest variant where 0 is absent); ``frames``
    each pair's recorded time series (None where absent or unusable), ``unrecorded`` the pairs
    with no time-series file, in report order; ``problems`` one sentence per input that could
    not be used."""

    dir: Path
    manifest: dict
    summary: pd.DataFrame
    problems: list[str] = dataclasses.field(default_factory=list)
    mix: pd.DataFrame | None = None  # mix.csv (compare --weight), when present and usable
    frames: dict[tuple[str, str], pd.DataFrame | None] = dataclasses.field(default_factory=dict)
    unrecorded: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    architectures: list[str] = dataclasses.field(init=False)
    cycles: list[str] = dataclasses.field(init=False)
    n_variants: int = dataclasses.field(init=False)
    rows0: dict[tuple[str, str], Row] = dataclasses.field(init=False)

    def __post_init__(self) -> None:
        summary, manifest = self.summary, self.manifest
        self.architectures = list(dict.fromkeys(summary["architecture"]))
        cycles = list(dict.fromkeys(summary["cycle"]))
        listed = [c for c in manifest.get("cycles", {}) if c in cycles]
        self.cycles = listed + [c for c in cycles if c not in listed]
        self.n_variants = int(summary.groupby(["architecture", "cycle"]).size().max())
        self.rows0 = {}
        for (arch, cycle), grp in summary.groupby(["architecture", "cycle"], sort=False):
            self.rows0[(arch, cycle)] = grp.sort_values("variant").iloc[0].to_dict()

    def pairs(self) -> list[tuple[str, str]]:
        """The (architecture, cycle) pairs of the comparison in report order: cycle by cycle,
        the architectures in their order within each."""
        return [(a, c) for c in self.cycles for a in self.architectures if (a, c) in self.rows0]

    def timeseries_path(self, arch: str, cycle: str) -> Path:
        return timeseries_path(self.dir, arch, cycle)

    def timeseries(self, arch: str, cycle: str) -> pd.DataFrame | None:
        """The recorded time series of a pair, or None (absent or unusable: see ``problems``)."""
        return self.frames.get((arch, cycle))


def timeseries_path(run_dir: Path, arch: str, cycle: str) -> Path:
    """``timeseries/<architecture>__<cycle>.csv`` of a run folder (names made file-safe)."""
    return run_dir / "timeseries" / f"{file_name(arch)}__{file_name(cycle)}.csv"


def read_timeseries(run_dir: Path, arch: str, cycle: str, problems: list[str]) -> pd.DataFrame | None:
    """A pair's time series with its numeric columns, or None: absent, or unusable (one
    sentence appended to ``problems``)."""
    path = timeseries_path(run_dir, arch, cycle)
    if not path.is_file():
        return None
    rel = path.relative_to(run_dir).as_posix()
    try:
        frame = pd.read_csv(path, comment="#")
    except Exception as exc:
        problems.append(f"The time series {rel} could not be read ({type(exc).__name__}: {exc}).")
        return None
    if "time_s" not in frame.columns or len(frame) < 2:
        problems.append(
            f"The time series {rel} has no time_s column or fewer than two rows, so it is not drawn.")
        return None
    frame = frame.apply(pd.to_numeric, errors="coerce")
    frame = frame.loc[:, frame.notna().any()]
    if "time_s" not in frame.columns or frame["time_s"].notna().sum() < 2:
        problems.append(f"The time series {rel} has no numeric time_s values, so it is not drawn.")
        return None
    return frame


def _check_manifest(manifest, file: str) -> dict:
    if not isinstance(manifest, dict):
        raise InputError(f"manifest.json must hold a JSON object, not a {type(manifest).__name__}.", file=file)
    for key, (typ, what) in _MANIFEST_TYPES.items():
        if key in manifest and manifest[key] is not None and not isinstance(manifest[key], typ):
            raise InputError(
                f"key '{key}' must be {what}, not a {type(manifest[key]).__name__}.", file=file, key=key
            )
    for key in ("limitations", "notes", "command_line"):
        for i, item in enumerate(manifest.get(key) or []):
            if not isinstance(item, (str, int, float)):
                raise InputError(f"item {i} of '{key}' must be a string, not a {type(item).__name__}.",
                                 file=file, key=key)
    for name, info in (manifest.get("cycles") or {}).items():
        if not isinstance(info, dict):
            raise InputError(f"cycle '{name}' must be described by an object, not a {type(info).__name__}.",
                             file=file, key=f"cycles.{name}")
    for arch, params in (manifest.get("parameters_si") or {}).items():
        if not isinstance(params, dict):
            raise InputError(f"the parameters of '{arch}' must be an object, not a {type(params).__name__}.",
                             file=file, key=f"parameters_si.{arch}")
        for pname, entry in params.items():
            if not isinstance(entry, dict):
                raise InputError(
                    f"parameter '{pname}' of '{arch}' must be an object with value, unit and source, "
                    f"not a {type(entry).__name__}.", file=file, key=f"parameters_si.{arch}.{pname}")
    return manifest


def _read_summary(path: Path) -> pd.DataFrame:
    file = str(path)
    try:
        frame = pd.read_csv(path, dtype={c: str for c in TEXT_COLUMNS}, keep_default_na=True)
    except pd.errors.EmptyDataError:
        raise InputError("summary.csv is empty (it needs a header and one row per architecture, cycle and variant).",
                         file=file) from None
    except (pd.errors.ParserError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"summary.csv is not a readable CSV table ({exc}).", file=file) from None
    frame.columns = [str(c).strip() for c in frame.columns]
    missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
    if missing:
        raise InputError(f"summary.csv lacks the column(s) {', '.join(missing)} (columns found: "
                         f"{', '.join(frame.columns) or 'none'}).", file=file, key=missing[0])
    if frame.empty:
        raise InputError("summary.csv has a header but no rows, so there is nothing to report.", file=file)
    for col in ("architecture", "cycle"):
        bad = frame[col].isna() | (frame[col].astype(str).str.strip() == "")
        if bad.any():
            raise InputError(f"row {int(np.flatnonzero(bad)[0]) + 2} has an empty '{col}'.", file=file, key=col)
        frame[col] = frame[col].astype(str).str.strip()
    frame["status"] = frame["status"].fillna("").astype(str).str.strip().str.lower()
    bad = ~frame["status"].isin(STATUSES)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"row {i + 2} has status '{frame['status'].iloc[i]}', but status must be one of "
                         f"{', '.join(STATUSES)}.", file=file, key="status")
    frame["reason"] = frame["reason"].fillna("").astype(str).str.strip() if "reason" in frame else ""
    if "variant" not in frame:
        frame["variant"] = 0
    variant = pd.to_numeric(frame["variant"], errors="coerce")
    bad = variant.isna() | (variant != np.round(variant))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"row {i + 2} has variant '{frame['variant'].iloc[i]}', which is not a whole number.",
                         file=file, key="variant")
    frame["variant"] = variant.astype(int)
    for col in NUMERIC_COLUMNS:
        if col not in frame:
            frame[col] = np.nan
            continue
        raw = frame[col]
        num = pd.to_numeric(raw, errors="coerce")
        bad = num.isna() & raw.notna() & (raw.astype(str).str.strip() != "")
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"row {i + 2}, column '{col}' holds '{raw.iloc[i]}', which is not a number.",
                             file=file, key=col)
        frame[col] = num.astype(float)
    dup = frame.duplicated(["architecture", "cycle", "variant"])
    if dup.any():
        i = int(np.flatnonzero(dup)[0])
        r = frame.iloc[i]
        raise InputError(f"row {i + 2} repeats architecture '{r['architecture']}', cycle '{r['cycle']}', "
                         f"variant {r['variant']}, which an earlier row already holds.", file=file)
    # derived columns where the extensions are missing
    rel = frame["balance_residual_J"] / np.maximum(frame["shaft_energy_J"].abs(), 1.0)
    frame["balance_residual_rel"] = frame["balance_residual_rel"].fillna(rel)
    per_h = frame["fuel_L"] * 3600.0 / frame["duration_s"].where(frame["duration_s"] > 0)
    frame["fuel_L_per_h"] = frame["fuel_L_per_h"].fillna(per_h)
    return frame


def load_run(run_dir: str | os.PathLike[str]) -> RunData:
    """Read and check a run folder; raises InputError with one sentence when it does not fit."""
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise InputError("the run folder does not exist or is not a folder.", file=str(run_dir))
    mpath = run_dir / "manifest.json"
    if not mpath.is_file():
        raise InputError("the run folder has no manifest.json, so it is not a results folder written by "
                         "effcompare simulate or compare.", file=str(mpath))
    try:
        manifest = json.loads(mpath.read_text(encoding="utf-8"))
    except json.JSONDecodeError as exc:
        raise InputError(f"manifest.json is not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno}).",
                         file=str(mpath)) from None
    except UnicodeDecodeError:
        raise InputError("manifest.json is not UTF-8 text.", file=str(mpath)) from None
    _check_manifest(manifest, str(mpath))
    spath = run_dir / "summary.csv"
    if not spath.is_file():
        raise InputError("the run folder has no summary.csv, so there are no results to report.", file=str(spath))
    run = RunData(run_dir, manifest, _read_summary(spath))
    xpath = run_dir / "mix.csv"
    if xpath.is_file():  # optional: a mix.csv that cannot be read is reported, not fatal
        try:
            run.mix = _read_summary(xpath)
        except InputError as exc:
            run.problems.append(f"mix.csv could not be used: {str(exc).replace('summary.csv', 'mix.csv')}")
    for arch, cycle in run.pairs():  # after mix.csv: the problems in the order the report names them
        run.frames[(arch, cycle)] = read_timeseries(run_dir, arch, cycle, run.problems)
        if not timeseries_path(run_dir, arch, cycle).is_file():
            run.unrecorded.append((arch, cycle))
    return run


@dataclasses.dataclass(eq=False)
class SweepData:
    """A sizing folder (``effcompare size``): its manifest (``sweep``: axes, thresholds, limits,
    the recommended design) and ``sweep.csv``, a row per variant."""

    dir: Path
    manifest: dict
    sweep: pd.DataFrame


def load_sweep(run_dir: str | os.PathLike[str]) -> SweepData:
    """Read a sizing folder; InputError naming the file when manifest.json or sweep.csv is
    missing or unreadable, or the manifest has no ``sweep`` object."""
    d = Path(run_dir)
    mpath, spath = d / "manifest.json", d / "sweep.csv"
    for f in (mpath, spath):
        if not f.is_file():
            raise InputError("is not a sizing folder (no such file)", file=str(f))
    try:
        manifest = json.loads(mpath.read_text())
    except (ValueError, UnicodeDecodeError) as exc:
        raise InputError(f"is not valid JSON ({exc})", file=str(mpath)) from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("sweep"), dict):
        raise InputError("has no 'sweep' object, so it is not the manifest of a sizing sweep", file=str(mpath),
                         key="sweep")
    try:
        sweep = pd.read_csv(spath)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError) as exc:
        raise InputError(f"is not a readable CSV table ({exc})", file=str(spath)) from None
    return SweepData(d, manifest, sweep)


@dataclasses.dataclass
class StudyData:
    """A study folder (``effcompare study``): its manifest and its five tables."""

    dir: Path
    manifest: dict
    table: pd.DataFrame
    sensitivity: pd.DataFrame
    summary: pd.DataFrame
    mix: pd.DataFrame
    standby: pd.DataFrame


def load_study(folder: str | os.PathLike[str]) -> StudyData:
    """The study folder's files (InputError naming the file when one is missing)."""
    d = Path(folder)

    def csv(name):
        f = d / name
        if not f.is_file():
            raise InputError("is not a study folder (no such file)", file=str(f))
        return pd.read_csv(f, keep_default_na=False, na_values=[""])

    f = d / "manifest.json"
    if not f.is_file():
        raise InputError("is not a study folder (no such file)", file=str(f))
    try:
        manifest = json.loads(f.read_text())
    except ValueError as exc:
        raise InputError(f"is not valid JSON ({exc})", file=str(f)) from None
    return StudyData(d, manifest, csv("study.csv"), csv("sensitivity.csv"), csv("summary.csv"), csv("mix.csv"),
                     csv("standby.csv"))
