"""Parameter files: unit-bearing TOML in, validated SI parameters out.

A parameter file is TOML. Each numeric parameter is an inline table::

    displacement = { value = 18, unit = "cm^3/rev", source = "paper Table 2", min = 0 }

``source`` is required (the paper, a named public source, or the word "assumption").
``min``/``max`` (in the parameter's unit) and ``positive = true`` bound it. Other entries are
``{ file = "...", source = "..." }`` (a data file, resolved next to the parameter file) and
``{ choice = "...", options = [...], source = "..." }`` (a structural choice, static under jit).
The ``[meta]`` table names the architecture and may include other files (``include = [...]``)
whose groups are merged in (the shared vehicle file).

Inside the code parameters are a :class:`ParamTree`: a frozen pytree of float arrays reached by
attribute (``p.pump.displacement``), so that a batch of design variants is just a tree whose
leaves carry a leading variant axis, and ``jax.vmap`` runs it.
"""

from __future__ import annotations

import collections.abc
import contextlib
import contextvars
import dataclasses
import hashlib
import math
import os
import tomllib
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .deferred import jnp
from .errors import InputError, exists, path_error, short
from .units import from_si, parse_unit, parse_value, si_unit_label, to_si

if TYPE_CHECKING:
    from .paramtree import ParamTree


def __getattr__(name: str) -> Any:
    """``ParamTree`` (effcompare/paramtree.py), imported when first named: registering it as a
    pytree imports JAX, which reading and writing parameter files does not need."""
    if name == "ParamTree":
        from .paramtree import ParamTree

        return ParamTree
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


@dataclasses.dataclass(frozen=True)
class Param:
    """One numeric parameter: its SI value, the unit files use for it, and its source."""

    path: str
    value_si: float
    unit: str
    source: str
    minimum_si: float | None = None
    maximum_si: float | None = None
    positive: bool = False
    description: str = ""
    origin: str = ""
    # the range an uncertain value may take (``range = [low, high]`` in the file, in its unit) and
    # why (``range_source``): what ``effcompare study`` samples and differentiates the saving over.
    # ``range_source = "fixed: <reason>"`` without a range: consciously not uncertain (a
    # requirement, a sizing axis, a controller setting, a table breakpoint), see ``fixed``
    range_si: tuple[float, float] | None = None
    range_source: str = ""
    # the parameter file's value where an override replaced it (None: not overridden)
    default_si: float | None = None

    @property
    def value(self) -> float:
        """Value in the file's unit."""
        return from_si(self.value_si, self.unit)

    @property
    def si_unit(self) -> str:
        return si_unit_label(self.unit)

    @property
    def fixed(self) -> bool:
        """Marked not uncertain in its file (``range_source = "fixed: <reason>"``, no range)."""
        return self.range_si is None and is_fixed_marker(self.range_source)

    @property
    def is_assumption(self) -> bool:
        """Its source names it an assumption (engineering judgement): it needs a range or a
        fixed marker (tests/test_assumption_ranges.py)."""
        return "assumption" in self.source.lower()

    def check(self, value_si: float, *, where: str) -> float:
        shown = f"{from_si(value_si, self.unit):g} {self.unit}"
        if not math.isfinite(value_si):
            raise InputError(f"key '{self.path}': value {shown} is not finite", file=where, key=self.path)
        if self.positive and not value_si > 0:
            raise InputError(
                f"key '{self.path}': value {shown} is not allowed, it must be greater than 0 {self.unit}",
                file=where,
                key=self.path,
            )
        if self.minimum_si is not None and value_si < self.minimum_si - 1e-12 * abs(self.minimum_si):
            raise InputError(
                f"key '{self.path}': value {shown} is below its minimum "
                f"{from_si(self.minimum_si, self.unit):g} {self.unit}",
                file=where,
                key=self.path,
            )
        if self.maximum_si is not None and value_si > self.maximum_si + 1e-12 * abs(self.maximum_si):
            raise InputError(
                f"key '{self.path}': value {shown} is above its maximum "
                f"{from_si(self.maximum_si, self.unit):g} {self.unit}",
                file=where,
                key=self.path,
            )
        return value_si


@dataclasses.dataclass(frozen=True)
class FileParam:
    path: str
    file: Path
    source: str


@dataclasses.dataclass(frozen=True)
class ChoiceParam:
    path: str
    value: str
    options: tuple[str, ...]
    source: str


@dataclasses.dataclass(frozen=True)
class ParamSet:
    """All parameters of one architecture (its own file plus the included shared files)."""

    name: str
    architecture: str
    params: Mapping[str, Param]
    files: Mapping[str, FileParam]
    choices: Mapping[str, ChoiceParam]
    meta: Mapping[str, Any]
    sources: tuple[Path, ...]

    def __contains__(self, path: str) -> bool:
        return path in self.params

    def _missing(self, path: str, what: str) -> InputError:
        files = ", ".join(str(f) for f in self.sources) or "(no file)"
        return InputError(f"key '{path}': the {what} is missing; architecture '{self.architecture}' needs it (read "
                          f"from {files}){_suggest(path, list(self.params) + list(self.choices))}",
                          file=str(self.sources[0]) if self.sources else None, key=path)

    def value(self, path: str) -> float:
        if path not in self.params:
            raise self._missing(path, "parameter")
        return self.params[path].value_si

    def choice(self, path: str) -> str:
        if path not in self.choices:
            raise self._missing(path, "choice")
        return self.choices[path].value

    def with_overrides(self, overrides: Mapping[str, Any], *, where: str = "--set") -> ParamSet:
        """Copy with parameters replaced.

        Values are strings with a unit (``"22 cm^3/rev"``), bare numbers in the unit ``list``
        shows, or floats already in SI when ``where == "si"``.
        """
        params = dict(self.params)
        choices = dict(self.choices)
        for path, raw in overrides.items():
            if path in choices:
                c = choices[path]
                if str(raw) not in c.options:
                    raise InputError(
                        f"key '{path}': value '{raw}' is not one of {', '.join(c.options)}",
                        file=where,
                        key=path,
                    )
                choices[path] = dataclasses.replace(c, value=str(raw))
                continue
            if path not in params:
                raise InputError(
                    f"key '{path}': no such parameter for architecture '{self.architecture}'"
                    f"{_suggest(path, list(params) + list(choices))}",
                    file=where,
                    key=path,
                )
            p = params[path]
            value_si = float(raw) if where == "si" else parse_value(str(raw), p.unit, where=where, key=path)
            default = p.default_si if p.default_si is not None else p.value_si
            params[path] = dataclasses.replace(p, value_si=p.check(value_si, where=where), origin=where,
                                               default_si=default)
        return dataclasses.replace(self, params=params, choices=choices)

    def tree(self) -> ParamTree:
        """The numeric parameters as a ParamTree of float64 scalars."""
        from .paramtree import ParamTree

        return ParamTree({k: jnp.asarray(v.value_si, dtype=jnp.float64) for k, v in self.params.items()})

    def resolved_si(self) -> dict[str, dict[str, Any]]:
        """Every resolved parameter in SI, for the manifest."""
        out: dict[str, dict[str, Any]] = {}
        for k, p in sorted(self.params.items()):
            out[k] = {"value": p.value_si, "unit": p.si_unit, "source": p.source,
                      "display": {"value": p.value, "unit": p.unit}}
            if p.range_si is not None:
                out[k]["range"] = {"low": from_si(p.range_si[0], p.unit), "high": from_si(p.range_si[1], p.unit),
                                   "unit": p.unit, "source": p.range_source}
            elif p.fixed:
                out[k]["fixed"] = p.range_source
            if p.default_si is not None and p.default_si != p.value_si:
                out[k]["override"] = p.origin
                out[k]["default_display"] = {"value": from_si(p.default_si, p.unit), "unit": p.unit}
        for k, c in sorted(self.choices.items()):
            out[k] = {"value": c.value, "unit": "", "source": c.source}
        for k, f in sorted(self.files.items()):
            out[k] = {"value": str(f.file), "unit": "file", "source": f.source, "sha256": sha256(f.file)}
        return out


class StaticReadError(TypeError):
    """An architecture read a numeric parameter from its ParamSet while its program was traced."""


_TRACING: contextvars.ContextVar[bool] = contextvars.ContextVar("effcompare_tracing", default=False)


@contextlib.contextmanager
def tracing() -> collections.abc.Iterator[None]:
    """While a simulation program is traced: a :class:`BuildView` refuses numeric reads that its
    architecture did not make when it was built (they would be constants of the program missing
    from the architecture's key)."""
    token = _TRACING.set(True)
    try:
        yield
    finally:
        _TRACING.reset(token)


class _RecordedParams(collections.abc.Mapping):
    """``ParamSet.params`` as a :class:`BuildView` hands it out: every read is recorded."""

    def __init__(self, view: BuildView):
        self._view = view

    def __getitem__(self, path: str) -> Param:
        return self._view._read_param(path)

    def __contains__(self, path) -> bool:
        return self._view.__contains__(path)

    def __iter__(self):
        self._view._read_paths()
        return iter(self._view._ps.params)

    def __len__(self) -> int:
        self._view._read_paths()
        return len(self._view._ps.params)


class BuildView:
    """A :class:`ParamSet` as an architecture sees it: what the architecture reads from it while
    it is built becomes part of its key.

    An architecture is built once from a ParamSet and compiled into a program that takes the
    numeric parameters as traced leaves (``ParamSet.tree()``). What the program holds as
    constants is its structure: the class, every choice and every file (by content), and any
    numeric parameter the architecture reads here as a Python number (``value``, ``params[...]``,
    ``in``): those reads are recorded. ``key()`` is all of it, so that two architectures built
    from parameter sets that differ only in numeric values they do not read here compare equal
    and share one compiled program (``solver._compiled``), and any difference in what the
    program holds makes them differ.

    After the build (``freeze``) reads are no longer recorded: the key must not change once the
    architecture is a dict key. A numeric read not made during the build raises
    :class:`StaticReadError` while a simulation program is traced (``tracing``), where it would
    be baked into a program shared with architectures of other values; outside a trace it is a
    plain host-side read.
    """

    __slots__ = ("_ps", "_reads", "_frozen", "_key")

    def __init__(self, ps: ParamSet):
        self._ps = ps
        self._reads: dict = {}
        self._frozen = False
        self._key: tuple | None = None

    def __repr__(self) -> str:
        return f"BuildView({self._ps.name!r})"

    def __getstate__(self):
        return {k: getattr(self, k) for k in self.__slots__}

    def __setstate__(self, state):
        for k, v in state.items():
            object.__setattr__(self, k, v)

    @property
    def paramset(self) -> ParamSet:
        """The ParamSet itself (its reads are not recorded)."""
        return self._ps

    # ---------------------------------------------------------------- recorded reads
    def _record(self, what, value):
        if not self._frozen:
            self._reads[what] = value
        elif what not in self._reads and _TRACING.get():
            kind, path = what
            traced = f"read it from the traced parameters p (p.{path}) or, " if kind == "parameter" else ""
            raise StaticReadError(
                f"architecture '{self._ps.architecture}' read the {kind} '{path}' from its parameter set while "
                f"its program was traced: {traced}if it must be a constant of the program, read it when the "
                "architecture is built (in __init__, where it becomes part of the architecture's key)"
            )
        return value

    def _read_param(self, path: str) -> Param:
        p = self._ps.params[path]
        # what the program can depend on: the value and its bounds, not where it came from
        self._record(("parameter", path), dataclasses.replace(p, source="", origin="", description=""))
        return p

    def _read_paths(self):
        self._record(("parameter paths", "*"), tuple(sorted(self._ps.params)))

    def value(self, path: str) -> float:
        return self._read_param(path).value_si

    def __contains__(self, path: str) -> bool:
        return self._record(("presence of", path), path in self._ps.params)

    @property
    def params(self) -> Mapping[str, Param]:
        return _RecordedParams(self)

    def tree(self) -> ParamTree:
        for path in self._ps.params:
            self._read_param(path)
        return self._ps.tree()

    # ---------------------------------------------------------------- always part of the key
    @property
    def choices(self) -> Mapping[str, ChoiceParam]:
        return self._ps.choices

    def choice(self, path: str) -> str:
        return self._ps.choice(path)

    @property
    def files(self) -> Mapping[str, FileParam]:
        return self._ps.files

    @property
    def architecture(self) -> str:
        return self._ps.architecture

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)
        value = getattr(self._ps, name)  # name, meta, sources, with_overrides, resolved_si, ...
        if not callable(value):
            self._record(("attribute", name), repr(value))
        return value

    # ---------------------------------------------------------------- the key
    def freeze(self) -> tuple:
        """Stop recording; the key (computed once: file digests are read here)."""
        if self._key is None:
            self._frozen = True
            ps = self._ps
            self._key = (
                ps.architecture,
                tuple(sorted((k, c.value) for k, c in ps.choices.items())),
                tuple(sorted((k, file_digest(f.file)) for k, f in ps.files.items())),
                tuple(sorted(self._reads.items(), key=lambda kv: kv[0])),
            )
        return self._key

    def key(self) -> tuple:
        """(architecture name, choices, (file parameter, sha256 of its content), the reads)."""
        return self.freeze()

    def static_reads(self) -> dict:
        """What the build read: {(kind, path): value}."""
        return dict(self._reads)


_DIGESTS: dict = {}


def file_digest(path: str | Path) -> str:
    """sha256 of a file's content, cached while its size and modification time stay the same."""
    st = os.stat(path)
    key = (str(path), st.st_size, st.st_mtime_ns)
    d = _DIGESTS.get(key)
    if d is None:
        d = _DIGESTS[key] = sha256(path)
    return d


def _suggest(name: str, candidates: Iterable[str]) -> str:
    import difflib

    best = difflib.get_close_matches(name, list(candidates), n=3, cutoff=0.5)
    return f" (did you mean {', '.join(best)}?)" if best else " (effcompare list shows the parameter paths)"


def sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 16), b""):
            h.update(chunk)
    return h.hexdigest()


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise InputError("file does not exist", file=str(path)) from None
    except IsADirectoryError:
        raise InputError("is a folder, not a parameter file", file=str(path)) from None
    except UnicodeDecodeError:
        raise InputError("is not a UTF-8 text (TOML) file", file=str(path)) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"is not valid TOML ({exc})", file=str(path)) from None
    except (OSError, ValueError) as exc:
        raise (path_error(exc, str(path), "parameter file") if isinstance(exc, OSError)
               else InputError("is not a file name (it holds a NUL byte)", file=str(path))) from None


def _walk(table: Mapping[str, Any], prefix: str, file: Path, out_p, out_f, out_c) -> None:
    where = str(file)
    for key, item in table.items():
        path = f"{prefix}{key}"
        if not isinstance(item, Mapping):
            raise InputError(
                f"key '{path}': expected an inline table with value, unit and source, got {item!r}",
                file=where,
                key=path,
            )
        if "value" in item:
            for req in ("unit", "source"):
                if req not in item:
                    raise InputError(f"key '{path}': the '{req}' entry is missing", file=where, key=path)
            value = item["value"]
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(
                    f"key '{path}': value {value!r} is not a number", file=where, key=path
                )
            unit = str(item["unit"])
            parse_unit(unit, where=where, key=path)
            lo = item.get("min")
            hi = item.get("max")
            rng = _read_range(item, path, unit, where)
            p = Param(
                path=path,
                value_si=0.0,
                unit=unit,
                source=str(item["source"]),
                minimum_si=None if lo is None else to_si(lo, unit),
                maximum_si=None if hi is None else to_si(hi, unit),
                positive=bool(item.get("positive", False)),
                description=str(item.get("description", "")),
                origin=where,
                range_si=rng,
                range_source=str(item.get("range_source", "")),
            )
            out_p[path] = dataclasses.replace(
                p, value_si=p.check(to_si(value, unit, where=where, key=path), where=where)
            )
            if rng is not None:
                _check_range(out_p[path], where)
        elif "file" in item:
            f = (file.parent / str(item["file"])).resolve()
            if not exists(f):  # False too for a name the system refuses (too long)
                raise InputError(f"key '{path}': file '{short(str(item['file']))}' does not exist", file=where,
                                 key=path)
            out_f[path] = FileParam(path, f, str(item.get("source", "")))
        elif "choice" in item:
            options = tuple(str(o) for o in item.get("options", [item["choice"]]))
            if str(item["choice"]) not in options:
                raise InputError(
                    f"key '{path}': choice '{item['choice']}' is not one of {', '.join(options)}",
                    file=where,
                    key=path,
                )
            out_c[path] = ChoiceParam(path, str(item["choice"]), options, str(item.get("source", "")))
        else:
            _walk(item, path + ".", file, out_p, out_f, out_c)


def _read_range(item: Mapping[str, Any], path: str, unit: str, where: str) -> tuple[float, float] | None:
    """``range = [low, high]`` (in the parameter's unit, with a ``range_source``) in SI, or None."""
    marker = item.get("range_source", "")
    if "range" not in item:
        if "range_source" in item and not is_fixed_marker(marker):
            raise InputError(f"key '{path}': 'range_source' is given without a 'range' (write 'fixed: <reason>' "
                             "to mark the value not uncertain)", file=where, key=path)
        if "range_source" in item and not str(marker).split(":", 1)[1].strip():
            raise InputError(f"key '{path}': range_source {marker!r} gives no reason after 'fixed:'", file=where,
                             key=path)
        return None
    if is_fixed_marker(marker):
        raise InputError(f"key '{path}': range_source {short(str(marker))!r} marks it fixed, yet a 'range' is "
                         "given: drop one of them", file=where, key=path)
    rng = item["range"]
    if (
        not isinstance(rng, list)
        or len(rng) != 2
        or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in rng)
    ):
        raise InputError(f"key '{path}': range {rng!r} is not a list of two numbers [low, high] in {unit}",
                         file=where, key=path)
    if not str(item.get("range_source", "")).strip():
        raise InputError(f"key '{path}': the range needs a 'range_source' (where it comes from, or why)",
                         file=where, key=path)
    return to_si(rng[0], unit, where=where, key=path), to_si(rng[1], unit, where=where, key=path)


FIXED_MARKER = "fixed:"


def unranged_assumptions(ps: ParamSet) -> list[str]:
    """The numeric parameters of ``ps`` whose source says "assumption" and that have neither a
    ``range`` nor a ``fixed: <reason>`` marker: an uncertainty the study would leave out unseen."""
    return [k for k, p in ps.params.items() if p.is_assumption and p.range_si is None and not p.fixed]


def is_fixed_marker(range_source: object) -> bool:
    """``range_source`` says the value is not uncertain (``"fixed: <reason>"``)."""
    return isinstance(range_source, str) and range_source.strip().lower().startswith(FIXED_MARKER)


def _check_range(p: Param, where: str) -> None:
    """InputError unless low <= value <= high and both ends pass the parameter's own bounds."""
    assert p.range_si is not None
    lo, hi = p.range_si
    shown = f"[{from_si(lo, p.unit):g}, {from_si(hi, p.unit):g}] {p.unit}"
    tol = 1e-12 * max(abs(lo), abs(hi), abs(p.value_si))
    if not (lo - tol <= p.value_si <= hi + tol) or not lo < hi:
        raise InputError(
            f"key '{p.path}': range {shown} must satisfy low < high and low <= value <= high "
            f"(value {p.value:g} {p.unit})",
            file=where,
            key=p.path,
        )
    for end in (lo, hi):
        p.check(end, where=where)


def load_param_file(path: str | Path) -> ParamSet:
    """Read an architecture parameter file (and the files it includes)."""
    path = Path(path).resolve()
    data = _read_toml(path)
    meta = data.pop("meta", None)
    if not isinstance(meta, Mapping) or "architecture" not in meta:
        raise InputError(
            "key 'meta.architecture': missing; the [meta] table must name the architecture",
            file=str(path),
            key="meta.architecture",
        )
    params: dict[str, Param] = {}
    files: dict[str, FileParam] = {}
    choices: dict[str, ChoiceParam] = {}
    sources = [path]
    includes = meta.get("include", [])
    if not isinstance(includes, list) or not all(isinstance(i, str) and i for i in includes):
        raise InputError(f"key 'meta.include': value {includes!r} is not a list of file names", file=str(path),
                         key="meta.include")
    for inc in includes:
        inc_path = (path.parent / inc).resolve()
        if not inc_path.is_file():
            raise InputError(f"key 'meta.include': the included file '{inc}' does not exist (looked for {inc_path})",
                             file=str(path), key="meta.include")
        inc_data = _read_toml(inc_path)
        inc_data.pop("meta", None)
        _walk(inc_data, "", inc_path, params, files, choices)
        sources.append(inc_path)
    _walk(data, "", path, params, files, choices)
    return ParamSet(
        name=str(meta.get("name", path.stem)),
        architecture=str(meta["architecture"]),
        params=params,
        files=files,
        choices=choices,
        meta=dict(meta),
        sources=tuple(sources),
    )


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        v = float(v)
        return ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")) if not math.isfinite(v) else repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    import json

    return json.dumps(str(v), ensure_ascii=False)  # a JSON string is a TOML basic string


def _toml_inline(entries: Mapping[str, Any]) -> str:
    return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in entries.items()) + " }"


def param_file_text(ps: ParamSet) -> str:
    """A self-contained parameter file of ``ps``: the included files merged in, every parameter
    in its unit with its source and bounds, data files by absolute path (``load_param_file``
    reads it back, from any folder, to the same parameters)."""
    entries: dict[str, dict[str, Any]] = {}
    for k, p in ps.params.items():
        e: dict[str, Any] = {"value": p.value, "unit": p.unit, "source": p.source}
        if p.minimum_si is not None:
            e["min"] = from_si(p.minimum_si, p.unit)
        if p.maximum_si is not None:
            e["max"] = from_si(p.maximum_si, p.unit)
        if p.positive:
            e["positive"] = True
        if p.description:
            e["description"] = p.description
        if p.range_si is not None:
            e["range"] = [from_si(v, p.unit) for v in p.range_si]
            e["range_source"] = p.range_source
        elif p.fixed:
            e["range_source"] = p.range_source
        entries[k] = e
    for k, c in ps.choices.items():
        entries[k] = {"choice": c.value, "options": list(c.options), "source": c.source}
    for k, f in ps.files.items():
        entries[k] = {"file": str(Path(f.file).resolve()), "source": f.source}
    lines = [f"# Parameters of '{ps.name}' ({ps.architecture}), resolved from {', '.join(map(str, ps.sources))}.",
             "# Self-contained: the included files are merged in and data files named by absolute path.",
             "# Edit the values (each in its unit) and run: effcompare simulate -a THIS_FILE.toml -c CYCLE", ""]
    root = [k for k in entries if "." not in k]
    lines += [f"{k} = {_toml_inline(entries[k])}" for k in root]
    meta = {k: v for k, v in ps.meta.items() if k != "include"}
    lines += ["", "[meta]"] + [f"{k} = {_toml_value(v)}" for k, v in meta.items()]
    groups: dict[str, list[str]] = {}
    for k in entries:
        if "." in k:
            groups.setdefault(k.split(".", 1)[0], []).append(k)
    for g, keys in groups.items():
        lines += ["", f"[{g}]"] + [f"{k.split('.', 1)[1]} = {_toml_inline(entries[k])}" for k in keys]
    return "\n".join(lines) + "\n"


def broadcast_batch(tree: ParamTree, overrides: Mapping[str, np.ndarray]) -> tuple[ParamTree, int]:
    """A batched ParamTree: ``overrides`` (path -> (n,) SI arrays) over a single default tree.

    Every leaf gets the leading variant axis, so ``jax.vmap(..., in_axes=0)`` applies.
    """
    from .paramtree import ParamTree

    sizes = {np.shape(v)[0] for v in overrides.values()}
    if len(sizes) > 1:
        raise ValueError(f"batched overrides have different lengths {sizes}")
    n = sizes.pop() if sizes else 1
    flat = {}
    for k, v in tree.flat().items():
        if k in overrides:
            flat[k] = jnp.asarray(overrides[k], dtype=jnp.float64)
        else:
            flat[k] = jnp.broadcast_to(jnp.asarray(v, dtype=jnp.float64), (n,))
    missing = set(overrides) - set(flat)
    if missing:
        raise KeyError(f"unknown parameter paths {sorted(missing)}")
    return ParamTree(flat), n
