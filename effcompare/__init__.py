"""effcompare: energy-efficiency comparison of wheel-loader steering architectures."""

import os as _os
import sys as _sys

# JAX is not imported here (``effcompare --help`` and ``import effcompare`` need none of it): its
# two settings that effcompare fixes are passed by the environment variables JAX reads when it is
# imported, or set directly where it already is.
# Pressures in Pa next to volumes in m^3 and a stiff implicit step: float64 throughout.
if "jax" in _sys.modules:
    _sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    _os.environ["JAX_ENABLE_X64"] = "1"


def _cpu_devices() -> int:
    """CPU devices for JAX's CPU backend: ``EFFCOMPARE_DEVICES`` (a whole number >= 1), default one
    per core this process may run on. A batch of design variants is split over them, each part
    running its own adaptive loop at the same time (``solver.batch_devices``): on 2 cores 1.4x
    faster than one device (dc_pump static_loading, N = 1024; benchmarks/README.md)."""
    env = _os.environ.get("EFFCOMPARE_DEVICES", "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:  # at import: a warning and the default, not a traceback
            import warnings

            warnings.warn(f"EFFCOMPARE_DEVICES={env!r} is not a whole number of devices: "
                          "using one per core", stacklevel=2)
    try:
        return max(1, len(_os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, _os.cpu_count() or 1)


def set_cpu_devices(n: int) -> bool:
    """Ask JAX for ``n`` CPU devices; False (and nothing changed) once JAX's backend has started,
    where the count is fixed."""
    if "jax" not in _sys.modules:  # JAX reads it when imported
        _os.environ["JAX_NUM_CPU_DEVICES"] = str(int(n))
        return True
    try:
        _sys.modules["jax"].config.update("jax_num_cpu_devices", int(n))
    except RuntimeError:  # the backend is up: its device count stays
        return False
    return True


set_cpu_devices(_cpu_devices())

__version__ = "0.1.0"

_API = ("simulate", "compare", "size", "list_architectures", "list_cycles", "parameters", "Run", "Comparison", "Sweep",
        "linearize", "Linearization", "study", "Study", "tune", "Tuning")
__all__ = ["__version__", *_API]  # the public names; each is imported from effcompare/api.py on first use


def __getattr__(name: str):
    """The Python API (effcompare/api.py), imported on first use so that ``import effcompare`` stays cheap."""
    if name in _API:
        from . import api

        return getattr(api, name)
    raise AttributeError(f"module 'effcompare' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_API))
