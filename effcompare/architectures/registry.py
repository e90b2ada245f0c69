"""One registry of architectures.

Built-ins register here; external packages add architectures through the entry-point group
``effcompare.architectures`` (``name = "package.module:Class"``, the class defining
``default_params`` as a path to its parameter file).
"""

from __future__ import annotations

import difflib
import os
from importlib import metadata
from pathlib import Path

from ..errors import InputError, exists
from ..params import ParamSet, load_param_file
from ..paths import ARCHITECTURE_DIR
from .base import Architecture

_REGISTRY: dict[str, type[Architecture]] = {}
_DEFAULT_FILES: dict[str, Path] = {}
_ENTRY_POINTS_LOADED = False


def register(name: str, cls: type[Architecture], default_params: Path) -> None:
    _REGISTRY[name] = cls
    _DEFAULT_FILES[name] = Path(default_params)


def _load_entry_points() -> None:
    global _ENTRY_POINTS_LOADED
    if _ENTRY_POINTS_LOADED:
        return
    _ENTRY_POINTS_LOADED = True
    for ep in metadata.entry_points(group="effcompare.architectures"):
        if ep.name in _REGISTRY:
            continue
        cls = ep.load()
        register(ep.name, cls, Path(cls.default_params))


def names() -> list[str]:
    _load_entry_points()
    return list(_REGISTRY)


def default_params_file(name: str) -> Path:
    _load_entry_points()
    return _DEFAULT_FILES[name]


def architecture_class(name: str) -> type[Architecture]:
    _load_entry_points()
    if name not in _REGISTRY:
        raise InputError(f"architecture '{name}' is not registered (known: {', '.join(_REGISTRY)})", key="architecture")
    return _REGISTRY[name]


def resolve_architecture(name_or_path: str) -> tuple[Architecture, ParamSet]:
    """A built-in name as ``effcompare list`` prints it, or a path to a parameter file."""
    _load_entry_points()
    if name_or_path in _REGISTRY:
        path = _DEFAULT_FILES[name_or_path]
    else:
        path = Path(name_or_path)
        if not exists(path) or path.suffix.lower() != ".toml":
            best = difflib.get_close_matches(name_or_path, list(_REGISTRY), n=3, cutoff=0.4)
            hint = f"; did you mean {', '.join(best)}?" if best else ""
            raise InputError(
                f"architecture '{name_or_path}' is neither a registered architecture "
                f"({', '.join(_REGISTRY)}) nor an existing .toml parameter file{hint}",
                key="architecture",
            )
    ps = load_param_file(path)
    return build(ps), ps


def as_architecture(ref: str | os.PathLike[str] | ParamSet | Architecture) -> tuple[Architecture, ParamSet]:
    """``resolve_architecture`` for a name or path; a ParamSet is built, an architecture object
    is taken as it is (with its parameters)."""
    if isinstance(ref, Architecture):
        return ref, ref.paramset
    if isinstance(ref, ParamSet):
        return build(ref), ref
    if isinstance(ref, (str, os.PathLike)):
        return resolve_architecture(os.fspath(ref))
    raise InputError(f"architecture {ref!r} is not a name, a parameter file, a ParamSet or an architecture object",
                     key="architecture")


def build(ps: ParamSet) -> Architecture:
    cls = architecture_class(ps.architecture)
    try:
        return cls(ps)
    except KeyError as exc:  # a parameter, file or choice the architecture reads is not in the files
        path = str(exc.args[0]) if exc.args else "?"
        if path in ps.params or path in ps.files or path in ps.choices:
            raise  # present: not a missing key, a fault of the code
        files = ", ".join(str(f) for f in ps.sources) or "(no file)"
        raise InputError(f"key '{path}' is missing; architecture '{ps.architecture}' needs it (read from {files})",
                         file=str(ps.sources[0]) if ps.sources else None, key=path) from None


def _register_builtins() -> None:
    from .dc_pump import DCPump
    from .electric import Electric
    from .valve_hydrostatic import ValveHydrostatic

    register("dc_pump", DCPump, ARCHITECTURE_DIR / "dc_pump.toml")
    register("electric", Electric, ARCHITECTURE_DIR / "electric.toml")
    register("valve_hydrostatic", ValveHydrostatic, ARCHITECTURE_DIR / "valve_hydrostatic.toml")


_register_builtins()
