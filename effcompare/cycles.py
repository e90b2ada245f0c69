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

import hashlib
import os
from pathlib import Path
from typing import TYPE_CHECKING

from .bounds import MAX_ROWS, check_cycle_size, check_file_import
from .cycle_data import BOUNDS, MECHANICS, OPTIONAL, REQUIRED, Cycle, build_cycle
from .errors import InputError, exists, path_error, require_columns
from .paths import CYCLE_DIR
from .tables import parse_table

if TYPE_CHECKING:
    import pandas as pd

__all__ = ["BOUNDS", "MECHANICS", "OPTIONAL", "REQUIRED", "Cycle", "as_cycle", "builtin_cycles", "cycle_from_bytes",
           "cycle_from_frame", "load_cycle", "resolve_cycle"]

BUILTIN_DIR = CYCLE_DIR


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


def as_cycle(ref: str | os.PathLike[str] | Cycle | pd.DataFrame) -> Cycle:
    """``resolve_cycle`` for a name, path or log; a Cycle as it is; a pandas DataFrame through
    :func:`cycle_from_frame`."""
    if isinstance(ref, Cycle):
        return ref
    if isinstance(ref, (str, os.PathLike)):
        return resolve_cycle(os.fspath(ref))
    if hasattr(ref, "to_csv") and hasattr(ref, "columns"):
        return cycle_from_frame(ref)
    raise InputError(f"cycle {ref!r} is not a name, a cycle file, a Cycle or a DataFrame", key="cycle")


def cycle_from_frame(frame: pd.DataFrame, *, name: str | None = None, source: str | None = None,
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
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise InputError("is not a UTF-8 text (CSV) file", file=where) from None
    if text.count("\n") > MAX_ROWS:  # count the data rows before parsing them
        rows = sum(1 for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")) - 1
        if rows > MAX_ROWS:
            check_cycle_size(0.0, rows, where)
    table = parse_table(text, where,
                        no_rows="has no CSV rows (expected a header row with time_s, articulation_cmd_deg, ...)")
    require_columns(table.names, REQUIRED, where)
    table.check_fields()
    data = {c: table.numbers(c) for c in table.names}
    return build_cycle(table.header, data, where=where, path=path, sha256=hashlib.sha256(raw).hexdigest())
