"""Units at the file boundary: parse, check and convert to SI.

SI inside the code. Angles are a dimension of their own here (pint's default treats the radian
as dimensionless, which would let ``cm^3`` stand for ``cm^3/rev`` and ``Hz`` for ``rpm``): a
displacement must be given per revolution or per radian, a speed of rotation in rpm or rad/s.
Inside the code angles are in radians, so a displacement is carried in m^3/rad and a shaft speed
in rad/s; files show the units people use (cm^3/rev, rpm, bar, deg).
"""

from __future__ import annotations

import functools
import math
import re
from pathlib import Path

import pint

from .errors import InputError


@functools.lru_cache(maxsize=1)
def registry() -> pint.UnitRegistry:
    """The project's unit registry: pint's defaults with ``[angle]`` as a base dimension."""
    src = Path(pint.__file__).with_name("default_en.txt").read_text(encoding="utf-8")
    src = src.replace("radian = [] = rad", "radian = [angle] = rad", 1)
    import shutil
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="effcompare-units-"))
    try:
        # default_en.txt includes constants_en.txt by a relative path
        shutil.copy(Path(pint.__file__).with_name("constants_en.txt"), folder)
        (folder / "default_en.txt").write_text(src, encoding="utf-8")
        ureg: pint.UnitRegistry = pint.UnitRegistry(str(folder / "default_en.txt"), autoconvert_offset_to_baseunit=True)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    ureg.define("rev = revolution")
    return ureg


def _clean(text: str) -> str:
    return text.strip().replace("·", "*").replace("³", "^3").replace("²", "^2")


@functools.lru_cache(maxsize=1024)
def _unit(unit: str) -> pint.Unit:
    """``unit`` parsed by pint, once per spelling (pint's parser takes ~1 ms a call, and parameter
    files, sweeps and reports name the same few units thousands of times)."""
    ureg = registry()
    u = ureg.Unit(_clean(unit)) if unit.strip() not in ("", "1", "-") else ureg.dimensionless
    base = ureg.Quantity(1.0, u).to_base_units()  # what every use does with it (an exponent can overflow)
    if not math.isfinite(float(base.magnitude)):
        raise OverflowError(unit)
    return u


def parse_unit(unit: str, *, where: str = "", key: str = "") -> pint.Unit:
    """Parse a unit string, or raise InputError naming where it came from."""
    try:
        return _unit(unit)
    except Exception as exc:  # pint raises several kinds
        raise InputError(
            f"key '{key}': unit '{unit}' is not a unit this tool knows ({type(exc).__name__})",
            file=where or None,
            key=key,
        ) from None


_NUMBER = re.compile(r"^\s*[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?\s*$")


def to_si(value: float, unit: str, *, where: str = "", key: str = "") -> float:
    """Convert ``value`` in ``unit`` to SI base units (angles in radians)."""
    u = parse_unit(unit, where=where, key=key)
    try:
        q = registry().Quantity(float(value), u)
    except OverflowError:  # a TOML integer beyond a float's range
        raise InputError(f"key '{key}': value {str(value)[:40]}... is too large for a number", file=where or None,
                         key=key) from None
    return float(q.to_base_units().magnitude)


@functools.lru_cache(maxsize=1024)
def si_unit_label(unit: str) -> str:
    """Compact SI label for the base units of ``unit`` (for manifests)."""
    u = parse_unit(unit)
    base = registry().Quantity(1.0, u).to_base_units().units
    label = f"{base:~C}"
    return label or "1"


@functools.lru_cache(maxsize=1024)
def _si_magnitude(unit: str) -> float:
    """One ``unit`` in SI base units (the divisor of ``from_si``)."""
    return float(registry().Quantity(1.0, parse_unit(unit)).to_base_units().magnitude)


def from_si(value_si: float, unit: str) -> float:
    """Inverse of :func:`to_si`."""
    return float(value_si) / _si_magnitude(unit)


def parse_value(text: str, unit: str, *, where: str = "", key: str = "") -> float:
    """Parse ``"22 cm^3/rev"`` (or a bare number, meaning ``unit``) to SI.

    Raises InputError when the text is not a number with a unit, or when its unit does not
    fit the parameter's unit (a pressure given where a displacement is expected).
    """
    text = _clean(str(text))
    if _NUMBER.match(text):
        return to_si(float(text), unit, where=where, key=key)
    ureg = registry()
    m = re.match(r"^\s*([-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?)\s*(.+)$", text)
    if not m:
        raise InputError(
            f"key '{key}': value '{text}' is not a number followed by a unit "
            f"(expected e.g. '1.5 {unit}')",
            file=where or None,
            key=key,
        )
    number, unit_text = float(m.group(1)), m.group(2)
    given = parse_unit(unit_text, where=where, key=key)
    expected = parse_unit(unit, where=where, key=key)
    q = ureg.Quantity(number, given)
    if q.dimensionality != ureg.Quantity(1.0, expected).dimensionality:
        raise InputError(
            f"key '{key}': value '{text}' has unit '{unit_text}', which does not fit "
            f"this parameter's unit '{unit}'",
            file=where or None,
            key=key,
        )
    out = float(q.to_base_units().magnitude)
    if not math.isfinite(out):
        raise InputError(f"key '{key}': value '{text}' is not finite", file=where or None, key=key)
    return out
