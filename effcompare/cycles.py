"""Duty-cycle files: CSV with ``# key: value`` header lines, validated at load.

Format (see the results contract): required columns ``time_s`` (strictly increasing),
``articulation_cmd_deg``, ``speed_kmh``, ``engine_speed_rpm``; optional
``engine_base_torque_Nm`` and ``tire_friction``. Header keys: ``name``, ``source``, optional
``mechanics``: ``one_dof`` (standstill), ``three_dof`` (travelling at every row) or
``switching`` (stops and starts: 1-DOF below walking pace, 3-DOF above, blended with continuous
state; see effcompare/mechanics/switching.py). Default: ``one_dof`` when the machine never moves,
``three_dof`` when it always does, ``switching`` otherwise (the contract's default of
``three_dof`` "when any speed is non-zero" cannot run a standstill row: the tire model divides
by speed).
Values are linearly interpolated between rows.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .bounds import MAX_ROWS, check_cycle_size, check_file_import
from .errors import InputError, csv_rows, exists, path_error, require_columns
from .paths import CYCLE_DIR

REQUIRED = ("time_s", "articulation_cmd_deg", "speed_kmh", "engine_speed_rpm")
OPTIONAL = ("engine_base_torque_Nm", "tire_friction")
MECHANICS = ("one_dof", "three_dof", "switching")

# Plausibility bounds: what a frame-steered loader can do. Outside them the file is wrong.
BOUNDS = {
    "articulation_cmd_deg": (-50.0, 50.0),
    "speed_kmh": (-45.0, 60.0),
    "engine_speed_rpm": (300.0, 4000.0),
    "engine_base_torque_Nm": (-200.0, 3000.0),
    "tire_friction": (0.05, 1.5),
}

BUILTIN_DIR = CYCLE_DIR


@dataclasses.dataclass(frozen=True)
class Cycle:
    """A duty cycle in SI: time [s], articulation command [rad], speed [m/s], engine speed
    [rad/s], base engine torque [N m], tire-ground friction [-] (NaN: the vehicle's default)."""

    name: str
    source: str
    mechanics: str
    time: np.ndarray
    articulation_cmd: np.ndarray
    speed: np.ndarray
    engine_speed: np.ndarray
    base_torque: np.ndarray
    tire_friction: np.ndarray
    path: Path | None
    header: Mapping[str, str]
    sha256: str = ""

    @property
    def duration(self) -> float:
        return float(self.time[-1] - self.time[0])

    def describe(self) -> dict:
        return {
            "name": self.name,
            "duration_s": self.duration,
            "mechanics": self.mechanics,
            "speed_kmh": (float(self.speed.min() * 3.6), float(self.speed.max() * 3.6)),
            "articulation_deg": (
                float(np.degrees(self.articulation_cmd.min())),
                float(np.degrees(self.articulation_cmd.max())),
            ),
            "engine_rpm": (
                float(self.engine_speed.min() * 30 / math.pi),
                float(self.engine_speed.max() * 30 / math.pi),
            ),
            "source": self.source,
            **({"imported_from": self.header["imported_from"]} if "imported_from" in self.header else {}),
        }


def builtin_cycles() -> dict[str, Path]:
    return {p.stem: p for p in sorted(BUILTIN_DIR.glob("*.csv"))}


def resolve_cycle(name_or_path: str) -> Cycle:
    """A built-in name as ``effcompare list`` prints it, a path to a cycle file, or a measured log.

    A measured log is given by its mapping file (``MAPPING.toml``, whose ``log`` key names the
    log) or as ``LOG.csv::MAPPING.toml`` (the same mapping for several logs); see
    :mod:`effcompare.logs`.
    """
    builtins = builtin_cycles()
    if name_or_path in builtins:
        return load_cycle(builtins[name_or_path])
    if "::" in name_or_path or name_or_path.lower().endswith(".toml"):
        from .logs import load_log

        log, _, mapping = name_or_path.rpartition("::")
        return load_log(mapping, log or None)
    p = Path(name_or_path)
    if p.suffix.lower() == ".csv" or exists(p):
        return load_cycle(p)
    import difflib

    best = difflib.get_close_matches(name_or_path, list(builtins), n=3, cutoff=0.4)
    hint = f"; did you mean {', '.join(best)}?" if best else ""
    raise InputError(
        f"cycle '{name_or_path}' is neither a built-in cycle ({', '.join(builtins)}) nor an existing file{hint}",
        key="cycle",
    )


def as_cycle(ref) -> Cycle:
    """``resolve_cycle`` for a name, path or log; a Cycle as it is; a pandas DataFrame through
    :func:`cycle_from_frame`."""
    if isinstance(ref, Cycle):
        return ref
    if isinstance(ref, (str, os.PathLike)):
        return resolve_cycle(os.fspath(ref))
    if hasattr(ref, "to_csv") and hasattr(ref, "columns"):
        return cycle_from_frame(ref)
    raise InputError(f"cycle {ref!r} is not a name, a cycle file, a Cycle or a DataFrame", key="cycle")


def cycle_from_frame(frame, *, name: str | None = None, source: str | None = None,
                     mechanics: str | None = None) -> Cycle:
    """A cycle from a pandas DataFrame with a cycle file's columns (``time_s``,
    ``articulation_cmd_deg``, ``speed_kmh``, ``engine_speed_rpm``, optional
    ``engine_base_torque_Nm`` and ``tire_friction``), validated as a file is.

    ``name``, ``source`` and ``mechanics`` are the file's header keys: the arguments, else
    ``frame.attrs``; ``source`` defaults to 'a pandas DataFrame'."""
    header = {}
    for key, given in (("name", name), ("source", source), ("mechanics", mechanics)):
        value = given if given is not None else frame.attrs.get(key)
        if value is not None:
            header[key] = " ".join(str(value).split())
    header.setdefault("source", "a pandas DataFrame")
    where = f"cycle DataFrame '{header['name']}'" if "name" in header else "cycle DataFrame"
    text = "".join(f"# {k}: {v}\n" for k, v in header.items()) + frame.to_csv(index=False)
    return cycle_from_bytes(text.encode("utf-8"), where=where)


def load_cycle(path: str | Path) -> Cycle:
    path = Path(path)
    where = str(path)
    try:
        if path.is_file():
            check_file_import(path.stat().st_size, where)
        raw = path.read_bytes()
    except FileNotFoundError:
        raise InputError("cycle file does not exist", file=where) from None
    except IsADirectoryError:
        raise InputError("is a folder, not a cycle file", file=where) from None
    except (OSError, ValueError) as exc:  # ValueError: a NUL byte in the name
        raise (path_error(exc, where, "cycle file") if isinstance(exc, OSError)
               else InputError("is not a file name (it holds a NUL byte)", file=where)) from None
    return cycle_from_bytes(raw, where=where, path=path)


def cycle_from_bytes(raw: bytes, *, where: str, path: Path | None = None) -> Cycle:
    """A cycle from the bytes of a cycle file (``where`` names it in messages)."""
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError("is not a UTF-8 text (CSV) file", file=where) from None
    header: dict[str, str] = {}
    body: list[str] = []
    for line in text.splitlines():
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            kv = s[1:].split(":", 1)
            if len(kv) == 2:
                header[kv[0].strip()] = kv[1].strip()
            continue
        body.append(line)
    if not body:
        raise InputError("has no CSV rows (expected a header row with time_s, articulation_cmd_deg, ...)", file=where)
    if len(body) - 1 > MAX_ROWS:  # before parsing them
        check_cycle_size(0.0, len(body) - 1, where)
    rows = csv_rows(body, where)
    columns = [c.strip() for c in rows[0]]
    require_columns(columns, REQUIRED, where)
    data: dict[str, list[float]] = {c: [] for c in columns}
    for i, row in enumerate(rows[1:], start=2):
        if len(row) != len(columns):
            raise InputError(
                f"data row {i - 1} has {len(row)} fields, the header has {len(columns)}", file=where, key=f"row {i - 1}"
            )
        for c, v in zip(columns, row, strict=True):
            try:
                x = float(v)
            except ValueError:
                raise InputError(
                    f"column '{c}', data row {i - 1}: value '{v.strip()}' is not a number", file=where, key=c
                ) from None
            if not math.isfinite(x):
                raise InputError(
                    f"column '{c}', data row {i - 1}: value '{v.strip()}' is not finite", file=where, key=c
                )
            data[c].append(x)
    n = len(data["time_s"])
    if n < 2:
        raise InputError("needs at least two data rows", file=where)
    t = np.asarray(data["time_s"])
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if bad.size:
        k = int(bad[0])
        raise InputError(
            f"column 'time_s': value {t[k + 1]:g} at data row {k + 2} does not increase after {t[k]:g} (time must be "
            "strictly increasing)",
            file=where,
            key="time_s",
        )
    check_cycle_size(float(t[-1] - t[0]), n, where)
    for c, (lo, hi) in BOUNDS.items():
        if c not in data:
            continue
        arr = np.asarray(data[c])
        out = np.nonzero((arr < lo) | (arr > hi))[0]
        if out.size:
            k = int(out[0])
            raise InputError(
                f"column '{c}': value {arr[k]:g} at data row {k + 1} is outside the allowed range {lo:g} to {hi:g}",
                file=where,
                key=c,
            )
    speed = np.asarray(data["speed_kmh"]) / 3.6
    moving = np.abs(speed) >= 0.5
    default = "one_dof" if not moving.any() else ("three_dof" if moving.all() else "switching")
    mech = header.get("mechanics", default)
    if mech not in MECHANICS:
        raise InputError(
            f"header key 'mechanics': value '{mech}' is not one of {', '.join(MECHANICS)}", file=where, key="mechanics"
        )
    if mech == "three_dof" and np.any(np.abs(speed) < 0.5):
        raise InputError(
            "header key 'mechanics': 'three_dof' needs a travel speed of at least 1.8 km/h at every row "
            "(the linear tire model divides by speed); use 'switching' for cycles that stop and start",
            file=where,
            key="mechanics",
        )
    if "name" not in header:
        raise InputError("header key 'name' is missing (a line '# name: ...')", file=where, key="name")
    if "source" not in header:
        raise InputError(
            "header key 'source' is missing (a line '# source: ...' saying where the profile comes from)",
            file=where,
            key="source",
        )
    return Cycle(
        name=header["name"],
        source=header["source"],
        mechanics=mech,
        time=t,
        articulation_cmd=np.radians(np.asarray(data["articulation_cmd_deg"])),
        speed=speed,
        engine_speed=np.asarray(data["engine_speed_rpm"]) * math.pi / 30.0,
        base_torque=np.asarray(data.get("engine_base_torque_Nm", [0.0] * n)),
        tire_friction=np.asarray(data.get("tire_friction", [math.nan] * n)),
        path=path.resolve() if path is not None else None,
        header=header,
        sha256=hashlib.sha256(raw).hexdigest(),
    )
