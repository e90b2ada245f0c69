"""Figures and a report rebuilt from the files of a run folder alone.

The steps each have their module: loading.py reads a run folder's files into plain data
(``load_run`` -> ``RunData``, ``load_sweep`` -> ``SweepData``, ``load_study`` -> ``StudyData``;
no matplotlib); figures.py draws PNGs under ``figures/``; document.py, sweep.py and study.py
write ``report.md`` and a self-contained ``report.html`` from the loaded data
(``build_report(run_dir)`` does both steps for a compare or simulate folder). None imports the
simulation. The names below are imported on first use, so that ``effcompare.report.loading``
loads without matplotlib.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .document import build_report, write_report
    from .loading import RunData, StudyData, SweepData, load_run, load_study, load_sweep

_HOME = {"build_report": "document", "write_report": "document", "load_run": "loading", "RunData": "loading",
         "load_sweep": "loading", "SweepData": "loading", "load_study": "loading", "StudyData": "loading"}
__all__ = ["build_report", "load_run", "RunData", "load_study", "load_sweep", "StudyData", "SweepData", "write_report"]


def __getattr__(name: str) -> Any:
    """Each public name from its module (``_HOME``), imported when first asked for."""
    if name in _HOME:
        return getattr(import_module(f".{_HOME[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_HOME))
