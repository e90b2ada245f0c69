"""Simulation programs reused across processes: ``jax.export`` serialisations on disk.

Tracing and lowering a simulation program takes 5-10 s on 2 cores, and JAX's persistent
compilation cache (``workers.enable_compilation_cache``) saves only the XLA compile after it. So the
command line also keeps each program's StableHLO, serialised by ``jax.export``, in a store
folder: a later process that needs the same program deserialises it and compiles that (the
compilation cache then serves the compile too), without tracing the model again.

A stored program is named by a sha256 of what determines it: the description ``solver._compiled``
gives it (architecture class and structure key, mechanics, solver options, static sample and step
counts, vmapped or not, the devices a batch is split over), the arguments' tree structure, shapes
and dtypes, the XLA compile options, the JAX and jaxlib versions and a digest of effcompare's
source files. Any change to one of them is another name: the old file is never read again (an
edited model cannot run on a stale program). A description whose text holds an object address
(`` at 0x``) cannot name a program across processes: that program is traced as without the store.

Every program is run through the exported module, the first time too, so that the first process
and the later ones compile the same module (and the compilation cache serves the later ones).
Where exporting or loading fails (a custom call JAX does not guarantee stable, an unreadable file)
the program is jitted directly, as without the store, and the reason is logged (``events``: the
``programs`` entry of a run's manifest).

The store: ``$EFFCOMPARE_CACHE_DIR/programs`` or ``$XDG_CACHE_HOME/effcompare/programs`` (default
``~/.cache/effcompare/programs``), enabled by the command line (``enable``);
``EFFCOMPARE_CACHE=0`` or ``EFFCOMPARE_PROGRAM_CACHE=0`` keeps it off.
"""

from __future__ import annotations

import hashlib
import os
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from jax.export import Exported

_STORE: Path | None = None
_EVENTS: list[dict[str, Any]] = []
_LOCK = threading.Lock()
_SOURCES: str | None = None
SUFFIX = ".jaxexport"
_OFF = ("0", "false", "no", "off")


def cache_base() -> Path:
    """effcompare's cache folder: ``$EFFCOMPARE_CACHE_DIR``, else ``$XDG_CACHE_HOME/effcompare``
    (default ``~/.cache/effcompare``)."""
    env = os.environ.get("EFFCOMPARE_CACHE_DIR", "").strip()
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "effcompare"


def enable(folder: str | os.PathLike | None = None) -> Path | None:
    """Turn the store on (``folder``, default ``cache_base() / "programs"``) unless the
    environment turns it off; returns the folder in use, or None."""
    global _STORE
    for var in ("EFFCOMPARE_CACHE", "EFFCOMPARE_PROGRAM_CACHE"):
        if os.environ.get(var, "1").strip().lower() in _OFF:
            _STORE = None
            return None
    path = Path(folder) if folder is not None else cache_base() / "programs"
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:  # a read-only home: trace as without the store
        _STORE = None
        return None
    _STORE = path
    return path


def disable() -> None:
    """Turn the store off (programs are traced in every process)."""
    global _STORE
    _STORE = None


def store() -> Path | None:
    """The folder in use, or None."""
    return _STORE


def source_digest() -> str:
    """sha256 over effcompare's source files (names and contents): part of every program's name."""
    global _SOURCES
    if _SOURCES is None:
        root = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
        _SOURCES = h.hexdigest()
    return _SOURCES


def program_name(description: str, leaves_tree: str, shapes: tuple, compiler_options: dict) -> str | None:
    """The sha256 naming a program (module docstring), or None where the description cannot be
    reproduced by another process (an object address in its text)."""
    import jax
    import jaxlib

    if " at 0x" in description:
        return None
    parts = (description, leaves_tree, repr(shapes), repr(sorted(compiler_options.items())),
             jax.__version__, getattr(jaxlib, "__version__", ""), source_digest())
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


def log(name: str | None, how: str, reason: str = "") -> None:
    """One event: a program ``loaded`` from the store, ``exported`` to it, or ``traced`` (jitted
    directly: the store is off, or ``reason``)."""
    event = {"program": (name or "")[:16], "how": how}
    if reason:
        event["reason"] = reason
    with _LOCK:
        _EVENTS.append(event)


def events(since: int = 0) -> list[dict[str, Any]]:
    """The events of this process from index ``since`` on (``mark``)."""
    with _LOCK:
        return [dict(e) for e in _EVENTS[since:]]


def mark() -> int:
    """The index of the next event (``events(mark())`` later: those of a run)."""
    with _LOCK:
        return len(_EVENTS)


def merge(more: list[dict[str, Any]]) -> None:
    """Events of a worker process, added to this process's log."""
    with _LOCK:
        _EVENTS.extend(dict(e) for e in more)


def summary(evts: list[dict[str, Any]]) -> dict[str, Any]:
    """A manifest's ``programs`` entry: the store in use, counts by kind, and the events."""
    counts = {k: sum(1 for e in evts if e["how"] == k) for k in ("loaded", "exported", "traced")}
    return {"store": None if _STORE is None else str(_STORE), **counts, "events": evts}


def load(name: str) -> Exported | None:
    """The stored Exported of ``name``, or None (not stored, or unreadable: then logged)."""
    if _STORE is None:
        return None
    path = _STORE / (name + SUFFIX)
    try:
        blob = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        log(name, "traced", f"the stored program cannot be read ({exc.strerror})")
        return None
    try:
        from jax import export

        return export.deserialize(bytearray(blob))
    except Exception as exc:  # a truncated or foreign file: export it again
        log(name, "traced", f"the stored program cannot be deserialised ({type(exc).__name__})")
        return None


def save(name: str, exported: Exported) -> str:
    """Write ``exported`` under ``name`` (atomically: a reader never sees half a file); "" when
    stored, else why not."""
    if _STORE is None:
        return "the program store is off"
    path = _STORE / (name + SUFFIX)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    try:
        blob = bytes(exported.serialize())
    except Exception as exc:  # e.g. the flatbuffers package missing, or an unserialisable tree
        return f"not stored: {type(exc).__name__}: {str(exc)[:200]}"
    try:
        tmp.write_bytes(blob)
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        return f"not stored: {exc.strerror}"
    return ""


def describe(obj: Any) -> str:
    """A text of ``obj`` that another process reproduces: an architecture by its structure key
    (architectures/base.py), a mechanics model by its class and attributes (recursively), a
    dataclass, tuple or number by its repr. An object without a better text than its repr gives
    one with its address (``program_name`` then refuses it)."""
    structure = getattr(obj, "_structure", None)
    if structure is not None:
        return repr(structure)
    if isinstance(obj, (tuple, list)):
        return "(" + ", ".join(describe(o) for o in obj) + ")"
    if isinstance(obj, dict):
        return "{" + ", ".join(f"{k!r}: {describe(v)}" for k, v in sorted(obj.items())) + "}"
    from .mechanics import Mechanics

    if isinstance(obj, Mechanics):
        cls = type(obj)
        return f"{cls.__module__}.{cls.__qualname__}{describe(vars(obj))}"
    return repr(obj)
