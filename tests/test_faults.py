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


# ---------------------------------------------------------------------------- run folders
def test_a_non_empty_output_folder_is_refused_before_anything_runs(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    code = main(["simulate", "-a", "dc_pump", "-c", "no_such_cycle_anywhere", "-o", str(out)])
    err = _err(capsys)
    assert code == 2 and str(out) in err and "--overwrite" in err and len(err.splitlines()) == 1
    assert (out / "keep.txt").read_text() == "mine" and sorted(os.listdir(tmp_path)) == ["out"]


def test_an_output_folder_in_use_is_refused_with_the_pid(tmp_path, capsys):
    from effcompare.rundir import claimed, lock_path

    out = tmp_path / "out"
    with claimed(out):
        assert lock_path(out).read_text().strip() == str(os.getpid())
        code = _main_in_child(["simulate", "-a", "dc_pump", "-c", "static_loading", "-o", str(out)])
    assert code[0] == 2 and f"pid {os.getpid()}" in code[1] and len(code[1].strip().splitlines()) == 1
    assert not lock_path(out).exists()  # released with the claim


def _main_in_child(argv):
    import subprocess
    import sys

    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1]), "EFFCOMPARE_CACHE": "0"}
    r = subprocess.run([sys.executable, "-m", "effcompare", *argv], capture_output=True, text=True, env=env,
                       timeout=120)
    return r.returncode, r.stderr


def test_a_failed_write_leaves_no_folder_under_the_destination_name(tmp_path):
    from effcompare.rundir import write_folder

    out = tmp_path / "out"

    def half(folder):
        (folder / "summary.csv").write_text("architecture\n")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        write_folder(out, half)
    assert os.listdir(tmp_path) == []


def test_overwrite_replaces_the_folder_whole(tmp_path):
    from effcompare.errors import InputError
    from effcompare.rundir import write_folder

    out = tmp_path / "out"
    write_folder(out, lambda f: (f / "old.csv").write_text("1"))
    with pytest.raises(InputError, match="already holds files"):
        write_folder(out, lambda f: (f / "new.csv").write_text("2"))
    write_folder(out, lambda f: (f / "new.csv").write_text("2"), overwrite=True)
    assert os.listdir(out) == ["new.csv"] and os.listdir(tmp_path) == ["out"]


def test_a_sweep_folder_may_be_resumed_but_not_another_folder(tmp_path):
    from effcompare.errors import InputError
    from effcompare.rundir import check
    from effcompare.sizing import is_sweep_folder

    sweep, other = tmp_path / "sweep", tmp_path / "other"
    (sweep / "chunks").mkdir(parents=True)
    (sweep / "chunks" / "fingerprint.json").write_text("{}")
    other.mkdir()
    (other / "summary.csv").write_text("x")
    check(sweep, resumable=is_sweep_folder)
    with pytest.raises(InputError, match="already holds files"):
        check(other, resumable=is_sweep_folder)


def test_an_interrupted_sweep_keeps_its_chunks_beside_and_resumes(tmp_path, monkeypatch, capsys):
    from effcompare import sizing

    out = tmp_path / "sweep"
    seen = []

    def interrupted(*args, out_dir, **kw):
        (out_dir / "chunks").mkdir(parents=True, exist_ok=True)
        (out_dir / "chunks" / "d__c__00000.json").write_text("[]")
        raise KeyboardInterrupt

    def finishing(*args, out_dir, **kw):
        seen.extend(sorted(p.name for p in (out_dir / "chunks").iterdir()))
        (out_dir / "chunks" / "fingerprint.json").write_text("{}")
        (out_dir / "sweep.csv").write_text("variant\n0\n")
        return {"out_dir": out_dir}

    monkeypatch.setattr(sizing, "sweep", interrupted)
    with pytest.raises(KeyboardInterrupt):
        sizing.size("dc_pump", ["static_loading"], out_dir=out)
    assert not out.exists() and (tmp_path / ".sweep.partial" / "sweep" / "chunks" / "d__c__00000.json").is_file()
    assert "the same command resumes" in _err(capsys)
    monkeypatch.setattr(sizing, "sweep", finishing)
    assert sizing.size("dc_pump", ["static_loading"], out_dir=out)["out_dir"] == out
    assert seen == ["d__c__00000.json"]
    assert sorted(os.listdir(tmp_path)) == ["sweep"] and (out / "sweep.csv").is_file()
    seen.clear()
    sizing.size("dc_pump", ["static_loading"], out_dir=out)  # a finished sweep, rerun: its chunks are reused
    assert "d__c__00000.json" in seen


# ---------------------------------------------------------------------------- checks before computing
def _refused(capsys, argv, code, *fragments):
    got = main(argv)
    err = _err(capsys)
    assert got == code, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    for f in fragments:
        assert f in err, err
    return err


SIZE = ["size", "-a", "dc_pump", "-c", "static_loading", "--grid", "pump.displacement=16:20:2"]


def test_output_naming_an_existing_file_is_bad_input(tmp_path, capsys):
    f = tmp_path / "results.txt"
    f.write_text("not a folder")
    _refused(capsys, ["simulate", "-a", "dc_pump", "-c", "static_loading", "-o", str(f)], 2, str(f), "existing file")
    _refused(capsys, [*SIZE, "-o", str(f / "sub")], 2, str(f), "is a file")
    assert sorted(os.listdir(tmp_path)) == ["results.txt"] and f.read_text() == "not a folder"


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root writes into read-only folders")
def test_output_in_a_read_only_folder_is_bad_input(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        _refused(capsys, ["simulate", "-a", "dc_pump", "-c", "static_loading", "-o", str(ro / "out")], 2,
                 str(ro), "not writable")
    finally:
        ro.chmod(0o755)


def test_a_scheduler_that_does_not_answer_ends_the_run_at_once(tmp_path, capsys):
    import socket
    import time

    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.time()
    _refused(capsys, [*SIZE, "--scheduler", f"tcp://127.0.0.1:{port}", "-o", str(tmp_path / "out")], 1,
             f"127.0.0.1:{port}", "no Dask scheduler answers")
    assert time.time() - t0 < 10
    assert os.listdir(tmp_path) == []
    _refused(capsys, [*SIZE, "--scheduler", "tcp://:x", "-o", str(tmp_path / "out")], 2, "--scheduler")



def test_an_address_that_answers_but_is_no_scheduler_ends_in_one_sentence(tmp_path, capsys):
    import socket
    import threading

    pytest.importorskip("distributed")
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen()

    def answer():  # accept every connection and answer with bytes that are no Dask message
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            with conn:
                conn.sendall(b"\xff" * 64)

    threading.Thread(target=answer, daemon=True).start()
    try:
        port = srv.getsockname()[1]
        _refused(capsys, [*SIZE, "--scheduler", f"tcp://127.0.0.1:{port}", "-o", str(tmp_path / "out")], 1,
                 "no Dask scheduler could be reached")
    finally:
        srv.close()
    assert os.listdir(tmp_path) == []

# ---------------------------------------------------------------------------- numbers out of range
@pytest.mark.parametrize("extra, fragment", [
    (["--chunk", "0"], "--chunk 0"),
    (["--chunk", "-3"], "--chunk -3"),
    (["--workers", "0"], "--workers '0'"),
    (["--max-variants", "0"], "--max-variants '0'"),
    (["--max-variants", "many"], "--max-variants 'many'"),
    (["--grid", "charge_pump.displacement=4:8:2", "--max-variants", "3"], "the grid has 4 variants"),
])
def test_out_of_range_numbers_are_bad_input(tmp_path, capsys, extra, fragment):
    _refused(capsys, [*SIZE, *extra, "-o", str(tmp_path / "o")], 2, fragment)
    assert os.listdir(tmp_path) == []


def test_a_grid_over_the_default_bound_is_refused_with_its_size(tmp_path, capsys):
    grid = ["--grid", "pump.displacement=10:20:1001", "--grid", "charge_pump.displacement=4:8:1000"]
    _refused(capsys, ["size", "-a", "dc_pump", "-c", "static_loading", *grid, "-o", str(tmp_path / "o")], 2,
             "1,001,000 variants", "--max-variants")


def test_compare_workers_zero_is_bad_input(tmp_path, capsys):
    _refused(capsys, ["compare", "-a", "dc_pump", "-c", "static_loading", "--workers", "0", "-o", str(tmp_path / "o")],
             2, "--workers")


# ---------------------------------------------------------------------------- parameter files
def test_params_writes_a_self_contained_file_that_loads_from_anywhere(tmp_path, capsys, monkeypatch):
    import math

    from effcompare.architectures.registry import resolve_architecture
    from effcompare.params import load_param_file

    f = tmp_path / "edit" / "my_dc_pump.toml"
    assert main(["params", "dc_pump", "-o", str(f), "--set", "pump.displacement=20 cm^3/rev"]) == 0, _err(capsys)
    text = f.read_text()
    assert "include =" not in text and "paper Table 2" in text and 'unit = "cm^3/rev"' in text
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    _, ps = resolve_architecture("dc_pump")
    ps = ps.with_overrides({"pump.displacement": "20 cm^3/rev"})
    copy = load_param_file(Path("..") / "edit" / "my_dc_pump.toml")
    assert list(copy.params) == list(ps.params) and copy.choices == ps.choices
    for k, p in ps.params.items():
        q = copy.params[k]
        assert math.isclose(q.value_si, p.value_si, rel_tol=1e-12), k
        assert (q.unit, q.source, q.positive) == (p.unit, p.source, p.positive), k
        assert (q.minimum_si is None) == (p.minimum_si is None) and (q.maximum_si is None) == (p.maximum_si is None), k
    assert {k: v.file for k, v in copy.files.items()} == {k: v.file for k, v in ps.files.items()}
    assert copy.architecture == ps.architecture and copy.sources == (f.resolve(),)
    resolve_architecture(str(f))  # builds: the architecture accepts it
    _refused(capsys, ["params", "dc_pump", "-o", str(f)], 2, str(f), "--overwrite")
    assert main(["params", "dc_pump", "-o", str(f), "--overwrite"]) == 0


def test_params_output_faults_are_bad_input(tmp_path, capsys):
    f = tmp_path / "file.txt"
    f.write_text("x")
    _refused(capsys, ["params", "dc_pump", "-o", str(tmp_path / "p.json")], 2, ".toml")
    _refused(capsys, ["params", "dc_pump", "-o", str(f / "p.toml")], 2, "is a file")
    _refused(capsys, ["params", "no_such_architecture", "-o", str(tmp_path / "p.toml")], 2, "no_such_architecture")
    assert sorted(os.listdir(tmp_path)) == ["file.txt"]


def test_a_missing_include_names_the_including_file_and_where_it_looked(tmp_path, capsys):
    from effcompare.errors import InputError
    from effcompare.params import load_param_file

    f = tmp_path / "mine.toml"
    f.write_text('[meta]\narchitecture = "dc_pump"\ninclude = ["shared/vehicle.toml"]\n')
    with pytest.raises(InputError) as info:
        load_param_file(f)
    msg = str(info.value)
    assert str(f) in msg and "shared/vehicle.toml" in msg and str(tmp_path / "shared" / "vehicle.toml") in msg
    _refused(capsys, ["params", str(f), "-o", str(tmp_path / "p.toml")], 2, "meta.include", str(f))


def test_bad_input_leaves_no_folders_behind(tmp_path, capsys):
    out = tmp_path / "new" / "deeper" / "out"
    _refused(capsys, ["simulate", "-a", "no_such_arch", "-c", "static_loading", "-o", str(out)], 2, "no_such_arch")
    assert os.listdir(tmp_path) == []


def test_a_killed_runs_staging_folder_is_cleared_by_the_next_run(tmp_path):
    from effcompare.rundir import write_folder

    (tmp_path / ".out.tmp-999999" / "out").mkdir(parents=True)
    write_folder(tmp_path / "out", lambda f: (f / "summary.csv").write_text("x"))
    assert os.listdir(tmp_path) == ["out"]
