"""Type names for the array arguments of the model code (annotations only; no JAX import).

The component laws, mechanics and architectures run on traced JAX arrays inside ``jit``, ``vmap``
and ``grad``, and take Python floats for fixed widths and constants (``spos(x, 1e4)``); their
arithmetic is the same for both. ``Real`` names that pair: a formula of ``Real`` operands is a
``Real`` (a float when every operand is one), a ``jnp`` call on one is a ``jax.Array``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, TypeAlias

if TYPE_CHECKING:
    import jax
    import numpy as np

Real: TypeAlias = "jax.Array | float"

# a value the limits and summaries read with numpy or jax alike: one number, an array over the
# variants, or a traced value
Values: TypeAlias = "float | np.ndarray | jax.Array"

__all__ = ["Real", "Values"]
