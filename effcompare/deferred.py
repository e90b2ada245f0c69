"""``jax`` and ``jax.numpy`` for the model modules, imported on first use.

The architectures, their components, the mechanics and the parameter tree name ``jax`` and
``jnp`` at module level as usual, but take them from here: each is a stand-in that imports its
module on the first attribute read (when a model is traced, an array built). A command that only
reads what a model declares (``effcompare list``, ``params``, ``--help``: descriptions, parameter
files, limits, sizing axes) imports the model modules without JAX, whose import is 1-4 s; the
simulation's first trace imports it, with the settings effcompare/__init__.py left in the
environment for it (float64, the CPU device count). To a type checker they are the modules.
"""

from __future__ import annotations

import importlib
import sys
from typing import TYPE_CHECKING, Any


class _Deferred:
    """A module by name, imported when an attribute is first read (``sys.modules`` after that)."""

    def __init__(self, name: str):
        self._name = name

    def __getattr__(self, attr: str) -> Any:
        module = sys.modules.get(self._name)
        if module is None:
            module = importlib.import_module(self._name)
        return getattr(module, attr)

    def __repr__(self) -> str:
        state = "imported" if self._name in sys.modules else "not imported yet"
        return f"<deferred module {self._name!r} ({state})>"


if TYPE_CHECKING:
    import jax as jax
    import jax.numpy as jnp
else:
    jax = _Deferred("jax")
    jnp = _Deferred("jax.numpy")

__all__ = ["jax", "jnp"]
