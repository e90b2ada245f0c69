"""Faults and hostile input (issue #23): names as data, run folders, checks before computing.

Most tests here fail before any simulation (bad input, the file system) and take milliseconds;
one runs ``simulate`` on a 1 s cycle of three rows.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from effcompare.cli import main
from effcompare.names import MAX_LENGTH, file_name

HOSTILE = ["../../escape", "a/b", "a\\b", "nul\x00byte", "x" * 300, "Lenkzyklus-Öl-ß-転舵", "..", ".hidden", ""]


def _cycle(path: Path, name: str) -> Path:
    path.write_text(
        f"# name: {name}\n# source: a test\n# mechanics: one_dof\n"
        "time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm\n"
        "0,0,0,1500\n0.5,2,0,1500\n1.0,0,0,1500\n",
        encoding="utf-8",
    )
    return path


def _err(capsys) -> str:
    return capsys.readouterr().err.strip()


@pytest.mark.parametrize("name", HOSTILE + ["dc_pump", "static_loading"])
def test_file_name_is_safe(name):
    safe = file_name(name)
    assert safe and len(safe) <= MAX_LENGTH
    assert set(safe) <= set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789._-")
    assert ".." not in safe and not safe.startswith(".")
    assert file_name(name) == safe  # deterministic
    if name in ("dc_pump", "static_loading"):
        assert safe == name  # a safe name is kept as it is


def test_altered_names_do_not_collide():
    assert len({file_name(n) for n in ["a/b", "a\\b", "a_b", "a:b"]}) == 4


def test_hostile_cycle_name_writes_nothing_outside_the_output_folder(tmp_path, capsys):
    """A cycle whose ``# name:`` holds '..', '/', '\\' and non-ASCII: every file lands under -o, and
    the original name stays in summary.csv."""
    import pandas as pd

    name = "../../" + "évasion\\..\\" + "n" * 200
    cyc = _cycle(tmp_path / "hostile.csv", name)
    work = tmp_path / "work"
    work.mkdir()
    out = work / "out"
    before = {p for p in tmp_path.rglob("*")}
    code = main(["simulate", "-a", "dc_pump", "-c", str(cyc), "-o", str(out)])
    assert code == 0, _err(capsys)
    written = {p for p in tmp_path.rglob("*")} - before
    assert written
    for p in written:
        assert p.resolve().is_relative_to(out.resolve()), p
    (series,) = (out / "timeseries").glob("*.csv")
    assert series.name == f"dc_pump__{file_name(name)}.csv"
    assert pd.read_csv(out / "summary.csv").cycle[0] == name
