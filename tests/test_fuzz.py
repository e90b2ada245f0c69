"""Fuzz suite: generated malformed and extreme inputs end as a result or one sentence of bad input.

Generated (seeded) cases: cycle files, measured logs with their mapping files, parameter files
and their data files (truncations, random bytes, other encodings, huge and tiny numbers,
duplicated keys and columns, missing includes), ``--set`` values and random command lines.
Each is run through the reader in-process (fast); a few real ``python -m effcompare``
subprocesses check the whole path (exit status, stderr, files). Every case must end with a
result or an ``InputError`` (exit 2; 1 only for faults of the machine): no other exception, no
traceback, one line on stderr, nothing written outside the output folder.

Seed: ``EFFCOMPARE_FUZZ_SEED`` (default fixed; ``random`` draws one), printed by each test;
``EFFCOMPARE_FUZZ_CASES`` scales the number of in-process cases (default 1).
"""

from __future__ import annotations

import os
import random
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from effcompare.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
_ENV_SEED = os.environ.get("EFFCOMPARE_FUZZ_SEED", "20261217").strip()
SEED = random.SystemRandom().randrange(2**31) if _ENV_SEED == "random" else int(_ENV_SEED)
SCALE = max(1, int(os.environ.get("EFFCOMPARE_FUZZ_CASES", "1")))

CYCLE = (
    "# name: fuzz\n# source: a generated test cycle\n"
    "time_s,articulation_cmd_deg,speed_kmh,engine_speed_rpm,engine_base_torque_Nm,tire_friction\n"
    "0,0,0,1500,50,0.7\n0.5,5,0,1500,60,0.7\n1.0,-3,0,1600,40,0.6\n1.5,0,0,1500,50,0.7\n"
)
LOG = "t_ms,ANG,VS,ES\n" + "".join(f"{10 * k},{(k % 40) * 10},{0.0},{1500 + k % 7}\n" for k in range(120))
MAPPING = (
    'log = "log.csv"\nname = "fuzzlog"\nsource = "generated"\nresample_interval = "10 ms"\nmax_gap = "100 ms"\n'
    '[columns.time_s]\ncolumn = "t_ms"\nunit = "ms"\n'
    '[columns.articulation_cmd_deg]\ncolumn = "ANG"\nunit = "deg"\nscale = 0.01\noffset = -2.0\n'
    '[columns.speed_kmh]\ncolumn = "VS"\nunit = "km/h"\n'
    '[columns.engine_speed_rpm]\ncolumn = "ES"\nunit = "rpm"\n'
)
NUMBERS = ["1e308", "1e309", "-1e309", "1e-320", "-0", "nan", "inf", "-inf", "0x10", "1_000", "", " ", "1e", "--1",
           "٣", "1,5", "12345678901234567890123456789", "0.0000000000000000001", "9" * 400, "1e-9", "-5", "NaN"]
JUNK = ["\x00", "\ufeff", "\r", "\n\n", '"', "'", ";", ",,,", "\t", "#", "# name: x", "é", "\udcff", "\u202e",
        "[", "]", "=", "{", "}", "\\", "::", "../", "~", "$HOME"]


def _mutate_text(rng: random.Random, text: str, numbers: bool = True) -> bytes:
    """One to three random edits of ``text``, returned as bytes (some in other encodings)."""
    s = text
    for _ in range(rng.randint(1, 3)):
        op = rng.randrange(11)
        i = rng.randrange(len(s) + 1) if s else 0
        if op == 0:  # truncate
            s = s[:i]
        elif op == 1:  # insert junk
            s = s[:i] + rng.choice(JUNK) + s[i:]
        elif op == 2 and numbers:  # replace a number-like token
            tokens = sorted({t for t in _split(s) if t and any(ch.isdigit() for ch in t)})
            if tokens:
                s = s.replace(rng.choice(tokens), rng.choice(NUMBERS), 1)
        elif op == 3:  # duplicate a line
            lines = s.splitlines(keepends=True)
            if lines:
                k = rng.randrange(len(lines))
                lines.insert(k, lines[k])
                s = "".join(lines)
        elif op == 4:  # drop a line
            lines = s.splitlines(keepends=True)
            if lines:
                del lines[rng.randrange(len(lines))]
                s = "".join(lines)
        elif op == 5:  # swap two lines
            lines = s.splitlines(keepends=True)
            if len(lines) > 1:
                a, b = rng.sample(range(len(lines)), 2)
                lines[a], lines[b] = lines[b], lines[a]
                s = "".join(lines)
        elif op == 6:  # a very long line
            s = s[:i] + "9" * rng.choice([1000, 100_000]) + s[i:]
        elif op == 7:  # delete a span
            s = s[:i] + s[i + rng.randint(1, 40):]
        elif op == 8:  # CRLF or CR line ends
            s = s.replace("\n", rng.choice(["\r\n", "\r"]))
        elif op == 9:  # a character doubled or dropped
            s = s[:i] + (s[i : i + 1] * 2 if rng.random() < 0.5 else "") + s[i + 1 :]
        else:  # nothing at all
            s = rng.choice(["", " ", "\n"])
    enc = rng.random()
    if enc < 0.08:
        return s.encode("utf-16", "surrogatepass")
    if enc < 0.16:
        return s.encode("latin-1", "replace")
    if enc < 0.22:
        raw = bytearray(s.encode("utf-8", "surrogatepass"))
        for _ in range(rng.randint(1, 8)):
            if raw:
                raw[rng.randrange(len(raw))] = rng.randrange(256)
        return bytes(raw)
    return s.encode("utf-8", "surrogatepass")


def _split(s: str) -> list[str]:
    out, cur = [], ""
    for ch in s:
        if ch in ",\n= \"'[]{}":
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return out


def _ends_well(fn) -> str:
    """'ok' or 'input' (InputError, one line); any other exception fails the test."""
    try:
        fn()
    except InputError as exc:
        msg = str(exc)
        assert msg and "\n" not in msg and "Traceback" not in msg, repr(msg)
        return "input"
    return "ok"


def _report(name: str, outcomes: dict) -> None:
    print(f"\n{name}: seed {SEED} (EFFCOMPARE_FUZZ_SEED={SEED} repeats it): {outcomes}")


def test_fuzz_cycle_files(tmp_path):
    from effcompare.cycles import cycle_from_bytes, load_cycle

    rng = random.Random(SEED)
    outcomes: dict[str, int] = {}
    for k in range(300 * SCALE):
        raw = _mutate_text(rng, CYCLE)
        try:
            how = _ends_well(lambda raw=raw: cycle_from_bytes(raw, where="fuzz.csv"))
        except Exception as exc:
            pytest.fail(f"case {k} (seed {SEED}): {type(exc).__name__}: {exc}; input {raw[:300]!r}")
        outcomes[how] = outcomes.get(how, 0) + 1
    f = tmp_path / "fuzz.csv"  # and through the file path: a folder, no file, unreadable bytes
    assert _ends_well(lambda: load_cycle(tmp_path)) == "input"
    assert _ends_well(lambda: load_cycle(tmp_path / "missing.csv")) == "input"
    f.write_bytes(b"\xff\xfe\x00")
    assert _ends_well(lambda: load_cycle(f)) == "input"
    _report("cycle files", outcomes)
    assert outcomes.get("input", 0) > 0


def test_fuzz_logs_and_mappings(tmp_path):
    from effcompare.logs import load_log

    rng = random.Random(SEED + 1)
    outcomes: dict[str, int] = {}
    for k in range(150 * SCALE):
        case = tmp_path / f"c{k}"
        case.mkdir()
        which = rng.random()
        base = MAPPING if k % 2 else MAPPING.replace('max_gap = "100 ms"\n', 'max_gap = "100 ms"\nfilter_hz = 2.0\n')
        mapping = _mutate_text(rng, base) if which < 0.6 else base.encode()
        log = _mutate_text(rng, LOG) if which >= 0.4 else LOG.encode()
        (case / "map.toml").write_bytes(mapping)
        (case / "log.csv").write_bytes(log)
        try:
            how = _ends_well(lambda case=case: load_log(case / "map.toml"))
        except Exception as exc:
            pytest.fail(f"case {k} (seed {SEED + 1}): {type(exc).__name__}: {str(exc)[:300]}; "
                        f"mapping {mapping[:400]!r}; log {log[:200]!r}")
        outcomes[how] = outcomes.get(how, 0) + 1
    _report("logs and mappings", outcomes)
    assert outcomes.get("input", 0) > 0 and outcomes.get("ok", 0) > 0


def test_fuzz_parameter_files(tmp_path):
    from effcompare.architectures.registry import as_architecture

    rng = random.Random(SEED + 2)
    base = (ROOT / "architectures" / "dc_pump.toml").read_text(encoding="utf-8")
    vehicle = (ROOT / "architectures" / "vehicle_compact_loader.toml").read_text(encoding="utf-8")
    loss_map = (ROOT / "architectures" / "data" / "pump_loss_map_18cc.csv").read_text(encoding="utf-8")
    outcomes: dict[str, int] = {}
    for k in range(60 * SCALE):
        case = tmp_path / f"p{k}"
        shutil.copytree(ROOT / "architectures" / "data", case / "data")  # the maps the files name
        which = rng.randrange(4)
        (case / "dc_pump.toml").write_bytes(_mutate_text(rng, base) if which == 0 else base.encode())
        if which != 1 or rng.random() < 0.7:  # else: a missing include
            (case / "vehicle_compact_loader.toml").write_bytes(_mutate_text(rng, vehicle) if which == 1
                                                               else vehicle.encode())
        (case / "data" / "pump_loss_map_18cc.csv").write_bytes(_mutate_text(rng, loss_map) if which == 2
                                                              else loss_map.encode())
        if which == 3:  # a value line with a generated number or unit
            text = base.replace("value = 18.0", f"value = {rng.choice(NUMBERS) or '0'}", 1)
            text = text.replace('unit = "cm^3/rev"', f'unit = "{rng.choice(["", "furlong", "cm^3", "rev", "m/s"])}"',
                                1) if rng.random() < 0.5 else text
            (case / "dc_pump.toml").write_text(text, encoding="utf-8")
        try:
            how = _ends_well(lambda case=case: as_architecture(str(case / "dc_pump.toml")))
        except Exception as exc:
            pytest.fail(f"case {k} (seed {SEED + 2}, kind {which}): {type(exc).__name__}: {exc}")
        outcomes[how] = outcomes.get(how, 0) + 1
    _report("parameter files", outcomes)
    assert outcomes.get("input", 0) > 0 and outcomes.get("ok", 0) > 0


def test_fuzz_overrides():
    from effcompare.architectures.registry import as_architecture, build

    rng = random.Random(SEED + 3)
    _, ps = as_architecture("dc_pump")
    paths = list(ps.params) + list(ps.choices) + ["no.such", "", "pump", "pump.displacement.x"]
    values = NUMBERS + ["22 cm^3/rev", "1e9 cm^3/rev", "-3 cm^3/rev", "3 furlong", "cross_connected_pair", "single",
                        "\"22 cm^3/rev\"", "22 cm^3", "0 bar", "1e-300 m", "true", "[1,2]"]
    outcomes: dict[str, int] = {}
    for k in range(400 * SCALE):
        sets = {rng.choice(paths): rng.choice(values) for _ in range(rng.randint(1, 3))}
        try:
            how = _ends_well(lambda sets=sets: build(ps.with_overrides(sets)))
        except Exception as exc:
            pytest.fail(f"case {k} (seed {SEED + 3}): {type(exc).__name__}: {exc}; --set {sets}")
        outcomes[how] = outcomes.get(how, 0) + 1
    _report("--set values", outcomes)
    assert outcomes.get("input", 0) > 0 and outcomes.get("ok", 0) > 0


class _WouldSimulate(Exception):
    """Raised where the command would start its first simulation: the inputs passed every check."""


def _random_command(rng: random.Random, tmp: Path) -> list[str]:
    cmd = rng.choice(["simulate", "compare", "size", "params", "report", "list", "bogus", ""])
    archs = ["dc_pump", "electric", "valve_hydrostatic", "nope", str(tmp / "missing.toml"), "", "../dc_pump"]
    cycles = ["static_loading", "short_loading", str(tmp / "cycle.csv"), str(tmp / "missing.csv"), "",
              f"{tmp / 'log.csv'}::{tmp / 'map.toml'}", str(tmp), "::", "a::b::c"]
    options = [
        ["--rtol", rng.choice(NUMBERS + ["1e-3", "0.1", "0"])], ["--dt", rng.choice(NUMBERS + ["1e-3"])],
        ["--solver", rng.choice(["adaptive", "fixed", "euler", ""])], ["--set", rng.choice(
            ["pump.displacement=22 cm^3/rev", "pump.displacement", "=", "no.such=1", "pump.displacement=furlong"])],
        ["--output-interval", rng.choice(NUMBERS + ["0.05"])], ["--chunk", rng.choice(["0", "-1", "1", "x", "1e9"])],
        ["--max-variants", rng.choice(["0", "1", "1e3", "x", "-5", "1.5", "nan"])],
        ["--grid", rng.choice(["pump.displacement=10:30:3", "pump.displacement=10:30:0", "x=1:2:3", "a", "=::",
                               "pump.displacement=1:2:1e9", "pump.displacement=nan:1:2"])],
        ["--workers", rng.choice(["0", "-1", "auto", "x", "1", "1e9"])],
        ["--weight", rng.choice(["static_loading=0.5", "x", "static_loading=-1", "nope=1"])],
        ["-o", rng.choice([str(tmp / "out"), str(tmp / "cycle.csv"), str(tmp / "cycle.csv" / "x"), ""])],
        ["--scheduler", rng.choice(["tcp://127.0.0.1:1", "nonsense", "tcp://:", "udp://x:1"])],
        ["--overwrite"], ["--refine"], ["--bogus-option"], [rng.choice(JUNK)],
    ]
    argv = [cmd] if cmd else []
    if cmd in ("simulate", "compare", "size"):
        argv += ["-a", rng.choice(archs)] if rng.random() < 0.9 else []
        argv += ["-c", rng.choice(cycles)] if rng.random() < 0.9 else []
    elif cmd == "params":
        argv += [rng.choice(archs)] if rng.random() < 0.9 else []
        argv += ["-o", rng.choice([str(tmp / "p.toml"), str(tmp / "p.txt"), str(tmp), ""])]
    elif cmd == "report":
        argv += [rng.choice([str(tmp), str(tmp / "missing"), str(tmp / "cycle.csv"), ""])]
    for _ in range(rng.randint(0, 4)):
        argv += rng.choice(options)
    return argv


def test_fuzz_command_lines(tmp_path, monkeypatch, capsys):
    """Random command lines in-process, up to the first simulation (replaced by a sentinel: a run
    would compile): exit 0 or 2 (1 for a fault of the machine), one line on stderr, no traceback,
    nothing created outside the output folder."""
    from effcompare import cases, cli, sizing

    def would_simulate(*a, **k):
        raise _WouldSimulate

    monkeypatch.setattr(cases, "simulate_cases", would_simulate)
    monkeypatch.setattr(sizing, "_execute", would_simulate)
    monkeypatch.setattr(sizing, "check_scheduler", would_simulate)  # no network in the fuzzer
    monkeypatch.chdir(tmp_path)
    (tmp_path / "cycle.csv").write_text(CYCLE, encoding="utf-8")
    (tmp_path / "log.csv").write_text(LOG, encoding="utf-8")
    (tmp_path / "map.toml").write_text(MAPPING, encoding="utf-8")
    inputs = {p.name for p in tmp_path.iterdir()}
    rng = random.Random(SEED + 4)
    outcomes: dict[str, int] = {}
    for k in range(100 * SCALE):
        argv = _random_command(rng, tmp_path)
        if argv[:1] == ["list"]:
            argv = ["list", "-a", "electric"]  # the one command that prints pages: once is enough
        capsys.readouterr()
        try:
            code = cli.main(argv)
        except _WouldSimulate:
            code = "simulates"
        except SystemExit as exc:  # argparse: a usage error
            code = exc.code
        except Exception as exc:
            pytest.fail(f"case {k} (seed {SEED + 4}): {shlex.join(argv)}: {type(exc).__name__}: {exc}")
        err = capsys.readouterr().err
        assert code in (0, 2, "simulates"), f"case {k}: {shlex.join(argv)} -> {code}: {err}"
        lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("effcompare") or
                 ln.startswith("Traceback")]
        if code == 2:
            assert len(err.strip().splitlines()) == 1, f"case {k}: {shlex.join(argv)}: {err}"
        assert "Traceback" not in err and not lines, f"case {k}: {shlex.join(argv)}: {err}"
        left = {p.name for p in tmp_path.iterdir()} - inputs - {"out", "p.toml", "results"}
        assert not left, f"case {k}: {shlex.join(argv)} left {left}"
        for extra in ("out", "p.toml", "results"):  # what a run may write: cleared for the next case
            p = tmp_path / extra
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
        outcomes[str(code)] = outcomes.get(str(code), 0) + 1
    _report("command lines", outcomes)
    assert outcomes.get("2", 0) > 0


@pytest.mark.parametrize("case", ["bad_cycle", "bad_params"] + (["bad_log", "bad_option"] if SCALE > 1 else []))
def test_fuzz_real_command_lines(tmp_path, case):
    """A few real subprocesses (each imports JAX: two by default, four with EFFCOMPARE_FUZZ_CASES > 1),
    each failing before any compile."""
    rng = random.Random(f"{SEED}-{case}")
    work = tmp_path / "work"
    work.mkdir()
    if case == "bad_cycle":
        raw = _mutate_text(rng, CYCLE)
        while raw == CYCLE.encode():
            raw = _mutate_text(rng, CYCLE)
        (work / "c.csv").write_bytes(raw + b"\n9,99999,0,1500,0,0.7\n")  # and a row out of bounds at the end
        args = ["simulate", "-a", "dc_pump", "-c", "c.csv", "-o", "out"]
    elif case == "bad_log":
        (work / "log.csv").write_text(LOG, encoding="utf-8")
        (work / "map.toml").write_bytes(MAPPING.replace('unit = "ms"', 'unit = "ms"\nunit = "s"').encode())
        args = ["simulate", "-a", "electric", "-c", "map.toml", "-o", "out"]
    elif case == "bad_params":
        text = (ROOT / "architectures" / "electric.toml").read_text(encoding="utf-8")
        (work / "e.toml").write_bytes(_mutate_text(rng, text)[: rng.randrange(50, 2000)])
        args = ["simulate", "-a", "e.toml", "-c", "static_loading", "-o", "out"]
    else:
        args = ["compare", "-c", "static_loading", "--output-interval", rng.choice(["0", "-1", "nan", "1e9"]),
                "-o", "out"]
    before = {p.relative_to(tmp_path) for p in tmp_path.rglob("*")}
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run([sys.executable, "-m", "effcompare", *args], cwd=work, env=env, capture_output=True,
                       text=True, timeout=120)
    print(f"seed {SEED}: {shlex.join(args)} -> {r.returncode}: {r.stderr.strip()}")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert {p.relative_to(tmp_path) for p in tmp_path.rglob("*")} == before  # not even -o
