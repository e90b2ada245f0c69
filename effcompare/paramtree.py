"""The parameters inside the code: a frozen pytree of arrays read by attribute (effcompare/params.py).

Its own module because registering it as a pytree imports JAX; ``effcompare.params.ParamTree``
names it too (imported on first use).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import jax


@jax.tree_util.register_pytree_node_class
class ParamTree:
    """Frozen mapping of dotted parameter paths to arrays, read by attribute.

    ``p.pump.displacement`` returns the leaf ``"pump.displacement"``. A missing parameter
    raises AttributeError naming the full path at trace time, i.e. when an architecture is
    validated, not in the middle of a run.
    """

    __slots__ = ("_flat", "_prefix")

    def __init__(self, flat: Mapping[str, Any], prefix: str = ""):
        object.__setattr__(self, "_flat", dict(flat))
        object.__setattr__(self, "_prefix", prefix)

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        full = self._prefix + name
        flat = self._flat
        if full in flat:
            return flat[full]
        pre = full + "."
        if any(k.startswith(pre) for k in flat):
            return ParamTree(flat, pre)
        raise AttributeError(f"parameter '{full}' is not defined")

    def __setattr__(self, name, value):
        raise AttributeError("ParamTree is frozen; use replace()")

    def __getitem__(self, path: str):
        return self._flat[self._prefix + path]

    def __contains__(self, path: str) -> bool:
        return (self._prefix + path) in self._flat

    def keys(self) -> list[str]:
        return list(self._flat)

    def flat(self) -> dict[str, Any]:
        return dict(self._flat)

    def replace(self, **updates: Any) -> ParamTree:
        flat = dict(self._flat)
        for k, v in updates.items():
            key = k.replace("__", ".")
            if key not in flat:
                raise KeyError(key)
            flat[key] = v
        return ParamTree(flat, self._prefix)

    def replace_paths(self, updates: Mapping[str, Any]) -> ParamTree:
        flat = dict(self._flat)
        for k, v in updates.items():
            if k not in flat:
                raise KeyError(k)
            flat[k] = v
        return ParamTree(flat, self._prefix)

    def tree_flatten(self) -> tuple[tuple[Any, ...], tuple[tuple[str, ...], str]]:
        keys = tuple(sorted(self._flat))
        return tuple(self._flat[k] for k in keys), (keys, self._prefix)

    @classmethod
    def tree_unflatten(cls, aux: tuple[tuple[str, ...], str], children: Iterable[Any]) -> ParamTree:
        keys, prefix = aux
        return cls(dict(zip(keys, children, strict=True)), prefix)
