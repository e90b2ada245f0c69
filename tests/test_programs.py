"""The store of exported programs (effcompare/programs.py): a second process loads the program the
first exported instead of tracing it, with the same results; a program's name changes with
anything that determines it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from effcompare import programs

ROOT = Path(__file__).resolve().parents[1]


def _simulate(tmp_path: Path, out: str) -> dict:
    env = {**os.environ, "EFFCOMPARE_CACHE": "1", "EFFCOMPARE_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("EFFCOMPARE_PROGRAM_CACHE", None)
    cmd = [sys.executable, "-m", "effcompare", "simulate", "-a", "dc_pump", "-c", "lane_change_20kmh",
           "-o", str(tmp_path / out)]
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads((tmp_path / out / "manifest.json").read_text())["programs"]


def test_a_second_process_loads_the_exported_program(tmp_path):
    first = _simulate(tmp_path, "first")
    assert first["store"] == str(tmp_path / "cache" / "programs")
    assert (first["exported"], first["loaded"], first["traced"]) == (1, 0, 0), first
    stored = sorted((tmp_path / "cache" / "programs").glob("*" + programs.SUFFIX))
    assert len(stored) == 1 and stored[0].name.startswith(first["events"][0]["program"])
    second = _simulate(tmp_path, "second")
    assert (second["exported"], second["loaded"], second["traced"]) == (0, 1, 0), second
    assert second["events"][0]["program"] == first["events"][0]["program"]
    a, b = (pd.read_csv(tmp_path / d / "summary.csv") for d in ("first", "second"))
    pd.testing.assert_frame_equal(a, b)  # the same program: the same numbers, bit for bit
    ts = "timeseries/dc_pump__lane_change_20kmh.csv"
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / "first" / ts), pd.read_csv(tmp_path / "second" / ts))
    # a file that is not an export (truncated, foreign) is exported again, not trusted
    stored[0].write_bytes(b"not a program")
    third = _simulate(tmp_path, "third")
    assert third["exported"] == 1 and third["loaded"] == 0 and "deserialised" in third["events"][0]["reason"]
    pd.testing.assert_frame_equal(a, pd.read_csv(tmp_path / "third" / "summary.csv"))


def test_the_name_changes_with_what_determines_the_program(monkeypatch):
    base = ("arch(dc_pump, choices, files), Standstill{}, SolverOptions(rtol=0.001)", "PyTreeDef((*, *))",
            (((256,), "float64"), ((512,), "float64")), {"xla_cpu_use_fusion_emitters": False})
    name = programs.program_name(*base)
    assert name is not None and name == programs.program_name(*base)  # reproducible
    others = [
        (base[0].replace("0.001", "0.002"), *base[1:]),  # a solver option
        (base[0].replace("dc_pump", "electric"), *base[1:]),  # the architecture's structure
        (base[0], "PyTreeDef((*, *, *))", *base[2:]),  # the arguments' tree
        (*base[:2], (((128,), "float64"), ((512,), "float64")), base[3]),  # the batch shape
        (*base[:2], (((256,), "float32"), ((512,), "float64")), base[3]),  # a dtype
        (*base[:3], {}),  # the compile options
    ]
    assert len({name, *(programs.program_name(*o) for o in others)}) == 1 + len(others)
    monkeypatch.setattr(programs, "_SOURCES", "0" * 64)  # an edited source file
    assert programs.program_name(*base) != name
    monkeypatch.setattr(programs, "_SOURCES", None)
    monkeypatch.setattr("jax.__version__", "0.0.0")  # another JAX
    assert programs.program_name(*base) != name
    # a text with an object address is not the same in another process: no name
    assert programs.program_name("<object at 0x7f00>", *base[1:]) is None


def test_descriptions_are_structural():
    from effcompare.architectures.registry import resolve_architecture
    from effcompare.mechanics import MODELS, UNION, Standstill, Union

    a, _ = resolve_architecture("dc_pump")
    b, _ = resolve_architecture("dc_pump")
    assert programs.describe(a) == programs.describe(b) and " at 0x" not in programs.describe(a)
    assert programs.describe(Standstill()) == programs.describe(MODELS["one_dof"])
    assert programs.describe(Union()) == programs.describe(UNION) and " at 0x" not in programs.describe(UNION)
    assert programs.describe(MODELS["one_dof"]) != programs.describe(MODELS["three_dof"])


@pytest.mark.parametrize("value", ["0", "off"])
def test_switched_off_by_the_environment(monkeypatch, tmp_path, value):
    monkeypatch.setenv("EFFCOMPARE_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("EFFCOMPARE_CACHE", "1")
    monkeypatch.setenv("EFFCOMPARE_PROGRAM_CACHE", value)
    try:
        assert programs.enable() is None and programs.store() is None
        monkeypatch.delenv("EFFCOMPARE_PROGRAM_CACHE")
        assert programs.enable() == tmp_path / "programs"
    finally:
        programs.disable()
