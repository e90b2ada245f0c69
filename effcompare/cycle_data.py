"""A duty cycle in SI and the checks every cycle passes, whatever it was read from.

:class:`Cycle` is what a run takes; :func:`build_cycle` makes one from the columns of a cycle
file (effcompare/cycles.py) or of a resampled measured log (effcompare/logs.py) and checks it:
time strictly increasing, the size bounds (effcompare/bounds.py), the plausibility bounds
:data:`BOUNDS`, the ``mechanics`` header key, ``name`` and ``source``. Both readers build on this
module, so neither imports the other's internals (cycles.resolve_cycle hands a log reference to
logs.load_log).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .bounds import check_cycle_size
from .errors import InputError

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
            **({"filtered": self.header["filtered"]} if "filtered" in self.header else {}),
        }


def build_cycle(header: Mapping[str, str], data: Mapping[str, np.ndarray], *, where: str, path: Path | None,
                sha256: str) -> Cycle:
    """A checked cycle from the ``# key: value`` ``header`` and the ``data`` columns (the cycle
    file's names and units: at least :data:`REQUIRED`, finite float arrays of one length).
    Messages name ``where`` and data rows counted from 1."""
    n = len(data["time_s"])
    if n < 2:
        raise InputError("needs at least two data rows", file=where)
    t = np.asarray(data["time_s"], dtype=np.float64)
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
    speed = np.asarray(data["speed_kmh"], dtype=np.float64) / 3.6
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
    base = data.get("engine_base_torque_Nm")
    mu = data.get("tire_friction")
    return Cycle(
        name=header["name"],
        source=header["source"],
        mechanics=mech,
        time=t,
        articulation_cmd=np.radians(np.asarray(data["articulation_cmd_deg"], dtype=np.float64)),
        speed=speed,
        engine_speed=np.asarray(data["engine_speed_rpm"], dtype=np.float64) * math.pi / 30.0,
        base_torque=np.asarray(base, dtype=np.float64) if base is not None else np.zeros(n),
        tire_friction=np.asarray(mu, dtype=np.float64) if mu is not None else np.full(n, math.nan),
        path=path.resolve() if path is not None else None,
        header=dict(header),
        sha256=sha256,
    )
