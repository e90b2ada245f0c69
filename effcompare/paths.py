"""Where the built-in parameter files and duty cycles live.

The repository keeps them at its top level (``architectures/``, ``architectures/data/``,
``duty_cycles/``). A wheel or ``pip install .`` ships the same folders inside the package, as
``effcompare/data/architectures`` and ``effcompare/data/duty_cycles`` (``pyproject.toml`` maps
them there at build time). An editable install and a plain source checkout have no
``effcompare/data`` and read the repository folders, so an edited parameter file takes effect at
once.

Both cases give real filesystem paths: parameter files include each other and name their data
maps by paths relative to themselves, and pip installs a wheel unzipped. A zipped install
(zipimport) is not supported.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def _package_dir() -> Path:
    found = resources.files(__package__ or "effcompare")
    if not isinstance(found, Path):
        raise RuntimeError(
            f"effcompare is installed where its files are not on the filesystem ({found!r}); "
            "install it unzipped (pip does) so its parameter files and duty cycles can be read"
        )
    return found.resolve()


PACKAGE_DIR = _package_dir()
INSTALLED_DATA_DIR = PACKAGE_DIR / "data"

# The repository checkout the package runs from (editable install, source tree), else None.
SOURCE_ROOT: Path | None = None if (INSTALLED_DATA_DIR / "architectures").is_dir() else PACKAGE_DIR.parent
# The folder holding architectures/ and duty_cycles/.
ROOT = INSTALLED_DATA_DIR if SOURCE_ROOT is None else SOURCE_ROOT

ARCHITECTURE_DIR = ROOT / "architectures"
CYCLE_DIR = ROOT / "duty_cycles"
RESULTS_DIR = Path("results")
