"""Ctrl-C (SIGINT) ends a command-line run within seconds, exit 130, one line, no partial folder
(effcompare/interrupt.py), also while the main thread is inside one long compiled XLA call and
while worker processes run.

Each test starts ``python -m effcompare`` on a 2,000 s cycle (minutes of simulation), sends
SIGINT once the run has started and waits at most ``GRACE_S`` for it to end: a run that ignored
the signal would still be simulating then.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

GRACE_S = 30.0  # the bound on the exit after SIGINT (the run it interrupts lasts minutes)
ROOT = Path(__file__).resolve().parents[1]


def _long_cycle(path: Path) -> Path:
    rows = "\n".join(f"{t},{30 * math.sin(t / 3):.4f},0,1500" for t in range(0, 2001))
    path.write_text("# name: long_slalom\n# source: a test: a slow slalom for 2000 s\n# mechanics: one_dof\n"
                    "time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm\n" + rows + "\n", encoding="utf-8")
    return path


def _interrupt(args: list[str], cwd: Path, started: bytes, group: bool) -> tuple[int, str, list[str]]:
    """Run effcompare, SIGINT it (its whole process group when ``group``: a Ctrl-C at the terminal)
    a few seconds after ``started`` appears on stderr; (exit status, stderr, children left alive)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen([sys.executable, "-m", "effcompare", *args], cwd=cwd, env=env, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE, start_new_session=True)
    buf = bytearray()

    def read():
        assert p.stderr is not None
        while chunk := p.stderr.read1(4096):
            buf.extend(chunk)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + 300
    while started not in buf and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.2)
    assert p.poll() is None, f"the run ended before it could be interrupted: {bytes(buf).decode()}"
    time.sleep(4.0)  # into the simulation (or the workers' start)
    kids = subprocess.run(["pgrep", "-P", str(p.pid)], capture_output=True, text=True).stdout.split()
    if group:
        os.killpg(p.pid, signal.SIGINT)
    else:
        p.send_signal(signal.SIGINT)
    try:
        rc = p.wait(timeout=GRACE_S)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        reader.join(timeout=5)
        pytest.fail(f"no exit within {GRACE_S} s of SIGINT")
    reader.join(timeout=5)
    assert p.stderr is not None
    p.stderr.close()
    time.sleep(0.5)

    def alive(pid: str) -> bool:
        try:
            return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
        except OSError:
            return False

    return rc, bytes(buf).decode("utf-8", "replace"), [k for k in kids if alive(k)]


def _tree(root: Path) -> set[str]:
    return {str(p.relative_to(root)) for p in root.rglob("*")}


def test_sigint_during_a_simulation_ends_it_with_130_and_no_folder(tmp_path):
    cyc = _long_cycle(tmp_path / "long.csv")
    before = _tree(tmp_path)
    rc, err, _ = _interrupt(["simulate", "-a", "dc_pump", "-c", str(cyc), "-o", "out/run"], tmp_path,
                            b" runs (", group=False)
    assert rc == 130, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == "effcompare: interrupted by SIGINT: nothing was written to out/run"
    assert _tree(tmp_path) == before  # no out/, no out/run.lock, no staging folder


def test_ctrl_c_at_the_terminal_ends_the_worker_processes_too(tmp_path):
    """SIGINT to the whole process group, as a terminal sends it, while ``compare --workers 2``
    runs: the workers (which ignore it) are ended by the parent, none is left, no traceback."""
    cyc = _long_cycle(tmp_path / "long.csv")
    before = _tree(tmp_path)
    # two architectures on the 2000 s cycle are estimated over the default CPU-time bound: lifted
    rc, err, left = _interrupt(["compare", "-a", "dc_pump", "-a", "electric", "-c", str(cyc), "--workers", "2",
                                "--max-cpu-hours", "inf", "-o", "out/cmp"], tmp_path, b" runs (", group=True)
    assert rc == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert [ln for ln in err.strip().splitlines() if "interrupted" in ln] == [
        "effcompare: interrupted by SIGINT: nothing was written to out/cmp"]
    assert left == []
    assert _tree(tmp_path) == before


def test_ctrl_c_ends_the_study_workers(tmp_path):
    """The same for ``study --workers 2``: SIGINT to the group while the two architectures are
    sized side by side on their workers; exit 130, one line, no worker left, no folder."""
    cyc = _long_cycle(tmp_path / "long.csv")
    before = _tree(tmp_path)
    rc, err, left = _interrupt(["study", "-a", "dc_pump", "-c", str(cyc), "--workers", "2", "--samples", "0",
                                "-o", "out/st"], tmp_path, b"study of", group=True)
    assert rc == 130, err
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert [ln for ln in err.strip().splitlines() if "interrupted" in ln] == [
        "effcompare: interrupted by SIGINT: nothing was written to out/st"]
    assert left == []
    assert _tree(tmp_path) == before
