"""Packaging: what pyproject.toml ships, and where effcompare.paths finds the built-in files.

.ci/run builds a wheel, installs it into a fresh venv and runs the command line from another
folder; these tests catch the cheap mistakes (a new subpackage or data file left out) without a build.
"""

from __future__ import annotations

import fnmatch
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

import effcompare
from effcompare import paths

REPO = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((REPO / "pyproject.toml").read_text(encoding="utf-8"))
SETUPTOOLS = PYPROJECT["tool"]["setuptools"]


def _package_dir(package: str) -> Path:
    """The source folder setuptools builds ``package`` from (the longest mapped prefix wins)."""
    mapping = SETUPTOOLS.get("package-dir", {})
    parts = package.split(".")
    for k in range(len(parts), 0, -1):
        prefix = ".".join(parts[:k])
        if prefix in mapping:
            return REPO / mapping[prefix] / Path(*parts[k:])
    return REPO / Path(*parts)


def test_every_subpackage_is_listed():
    code = {
        ".".join(p.parent.relative_to(REPO).parts)
        for p in (REPO / "effcompare").rglob("__init__.py")
    }
    listed = set(SETUPTOOLS["packages"])
    assert code <= listed, f"add to [tool.setuptools] packages in pyproject.toml: {sorted(code - listed)}"
    for package in listed:
        assert _package_dir(package).is_dir(), package


def test_every_builtin_file_ships():
    """Each file under architectures/ and duty_cycles/ matches a package-data pattern of its package."""
    data = SETUPTOOLS["package-data"]
    for package, top in SETUPTOOLS["package-dir"].items():
        for f in sorted((REPO / top).rglob("*")):
            if not f.is_file() or "__pycache__" in f.parts:
                continue
            rel = f.relative_to(REPO / top)
            owner = ".".join([package, *rel.parent.parts])
            patterns = data.get(owner, [])
            assert owner in SETUPTOOLS["packages"], f"{f}: add {owner!r} to [tool.setuptools] packages"
            assert any(fnmatch.fnmatch(f.name, p) for p in patterns), (
                f"{f} would not ship: add a pattern for it to [tool.setuptools.package-data] {owner!r}"
            )
    assert "py.typed" in data["effcompare"] and (REPO / "effcompare" / "py.typed").is_file()


def test_source_checkout_reads_the_repository_folders():
    if paths.SOURCE_ROOT is None:  # running against an installed wheel
        assert paths.ARCHITECTURE_DIR == Path(effcompare.__file__).resolve().parent / "data" / "architectures"
        return
    assert paths.SOURCE_ROOT == REPO
    assert paths.ARCHITECTURE_DIR == REPO / "architectures"
    assert paths.CYCLE_DIR == REPO / "duty_cycles"


def test_installed_layout_reads_the_package_data(tmp_path):
    """A copy laid out as the wheel installs it: the built-in files come from effcompare/data."""
    site = tmp_path / "site"
    shutil.copytree(REPO / "effcompare", site / "effcompare", ignore=shutil.ignore_patterns("__pycache__"))
    for package, top in SETUPTOOLS["package-dir"].items():
        shutil.copytree(REPO / top, site / Path(*package.split(".")))
    probe = (
        "from effcompare import paths, cycles\n"
        "from effcompare.architectures import registry\n"
        "from effcompare.cases import git_commit\n"
        "print(paths.SOURCE_ROOT)\n"
        "print(registry.default_params_file('dc_pump'))\n"
        "print(cycles.BUILTIN_DIR)\n"
        "print(git_commit())\n"
        "print(registry.resolve_architecture('dc_pump')[1].architecture)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(site)}
    out = subprocess.run(
        [sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    source_root, dc_pump, cycle_dir, commit, arch = out.stdout.splitlines()
    data = (site / "effcompare" / "data").resolve()
    assert source_root == "None"
    assert Path(dc_pump) == data / "architectures" / "dc_pump.toml"
    assert Path(cycle_dir) == data / "duty_cycles"
    assert commit == "None"
    assert arch == "dc_pump"  # includes and data maps resolve next to the installed file
