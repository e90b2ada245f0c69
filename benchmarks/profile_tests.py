"""Where the test suite's time goes: per test file, its tests' wall time and the part of it spent
tracing, lowering and compiling programs; per simulation program, the files and xdist workers
that compiled it.

    PYTHONPATH=benchmarks python -m pytest -p profile_tests     # record (xdist workers included)
    python benchmarks/profile_tests.py [DIR]                     # report

As a pytest plugin it writes one TSV per process into ``$EFFCOMPARE_SUITE_PROFILE`` (default
``$TMPDIR/effcompare-suite-profile``; the folder is emptied when a run starts) and prints the
folder at the end. Rows: ``TEST`` (a test's setup + call + teardown wall time), JAX's compile
events (``jax.monitoring``: tracing to a jaxpr, lowering to StableHLO, the XLA compile, and the
compile time a persistent-cache hit saved), and ``PROGRAM`` (each ``solver.Program.compile``: the
program's wall time to a callable, its description and argument shapes). A persistent-cache hit
is a compile event (loading the executable) and a saved one. Work inside spawned
processes (``--workers``, Dask) is not seen, only the wall time of the test that waits for it.

The report: the totals, the files by wall time (compile = XLA, trace = tracing + lowering, rest =
everything else: running programs, scipy, Python, subprocesses), the simulation programs by the
time spent getting them (``n``: compiles of it, ``xla``: of those the ones that ran XLA, neither
the in-process cache nor the persistent one serving it) and the programs XLA compiled more than
once. "XLA compile" in the totals includes loading executables from the persistent cache.
"""

from __future__ import annotations

import collections
import hashlib
import os
import re
import sys
import tempfile
import time
from pathlib import Path

import pytest

_KINDS = {
    "backend_compile_duration": "compile",
    "jaxpr_trace_duration": "trace",
    "jaxpr_to_mlir_module_duration": "lower",
    "compile_time_saved_sec": "saved",
}
_state = {"test": "<collection>", "program": ""}
_out = None


def folder() -> Path:
    return Path(os.environ.get("EFFCOMPARE_SUITE_PROFILE") or Path(tempfile.gettempdir()) / "effcompare-suite-profile")


def _write(*fields: object) -> None:
    global _out
    if _out is None:
        path = folder() / f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')}-{os.getpid()}.tsv"
        path.parent.mkdir(parents=True, exist_ok=True)
        _out = path.open("a", buffering=1)
    _out.write("\t".join(str(f).replace("\t", " ").replace("\n", " ") for f in fields) + "\n")


def pytest_configure(config: pytest.Config) -> None:
    import jax.monitoring

    if not os.environ.get("PYTEST_XDIST_WORKER"):  # the controlling process: a fresh folder
        folder().mkdir(parents=True, exist_ok=True)
        for f in folder().glob("*.tsv"):
            f.unlink()

    def listen(event: str, duration: float, **_: object) -> None:
        kind = _KINDS.get(event.rsplit("/", 1)[-1])
        if kind:
            _write(_state["test"], kind, f"{duration:.4f}", _state["program"])

    jax.monitoring.register_event_duration_secs_listener(listen)

    from effcompare import solver

    plain = solver.Program.compile

    def compile(self, *args):  # noqa: A001 (the wrapped method's name)
        import jax
        import numpy as np

        shapes = str(tuple(tuple(np.shape(x)) for x in jax.tree_util.tree_leaves(args)))
        key = hashlib.sha1((self.description + shapes).encode()).hexdigest()[:10]
        _state["program"] = key
        start = time.perf_counter()
        try:
            return plain(self, *args)
        finally:
            _write(_state["test"], "PROGRAM", f"{time.perf_counter() - start:.4f}", key, self.description, shapes[:200])
            _state["program"] = ""

    solver.Program.compile = compile


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    _state["test"] = item.nodeid
    start = time.perf_counter()
    yield
    _write(item.nodeid, "TEST", f"{time.perf_counter() - start:.4f}", "")


def pytest_unconfigure(config: pytest.Config) -> None:
    global _out
    if _out is not None:
        _out.close()
        _out = None
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        print(f"\nprofile_tests: the records are in {folder()}; "
              f"the report: python benchmarks/profile_tests.py {folder()}")


def _short(description: str) -> str:
    """Architecture class, mechanics, the options that are not their defaults, the static tail."""
    arch = re.match(r"\(<class '[\w.]+\.(\w+)'>", description)
    mech = re.findall(r"effcompare\.mechanics\.\w+\.(\w+)\{", description)
    opts = re.search(r"SolverOptions\((.*?)\)", description)
    shown = []
    if opts:
        for part in opts.group(1).split(", "):
            name, _, value = part.partition("=")
            if name in ("record", "method", "linear_solver", "scheme", "sparse_jacobian"):
                shown.append(f"{name}={value}")
    tail = description[description.rfind(")") + 1 :].strip(", ")
    model = "Union" if "Union" in mech else "+".join(dict.fromkeys(mech)) or "?"
    return f"{arch.group(1) if arch else description[:24]} {model} [{tail}] {' '.join(shown)}"


def report(path: Path) -> str:
    tests: collections.Counter[str] = collections.Counter()
    by_kind: dict[str, collections.Counter[str]] = {k: collections.Counter() for k in _KINDS.values()}
    workers: collections.Counter[str] = collections.Counter()
    programs: dict[str, dict] = {}
    for f in sorted(path.glob("*.tsv")):
        worker = f.stem.split("-")[0]
        for line in f.read_text().splitlines():
            p = line.split("\t")
            if len(p) < 3:
                continue
            test, kind, seconds = p[0], _KINDS.get(p[1], p[1]), float(p[2])
            module = test.split("::")[0]
            if kind == "TEST":
                tests[module] += seconds
                workers[worker] += seconds
            elif kind == "PROGRAM":
                entry = programs.setdefault(p[3], {"uses": [], "xla": 0})
                entry.update(what=_short(p[4]), shape=p[5][:40])
                entry["uses"].append((seconds, module.rsplit("/", 1)[-1], worker))
            elif kind in by_kind:
                by_kind[kind][module] += seconds
                if kind in ("compile", "saved") and len(p) > 3 and p[3]:  # inside a program's compile:
                    # an XLA compile, or a persistent-cache hit (a compile event and a saved event)
                    programs.setdefault(p[3], {"uses": [], "xla": 0})["xla"] += 1 if kind == "compile" else -1
    total = sum(tests.values())
    compile_s = sum(by_kind["compile"].values())
    trace_s = sum(by_kind["trace"].values()) + sum(by_kind["lower"].values())
    saved_s = max(0.0, sum(by_kind["saved"].values()))
    lines = [
        f"tests: {total:.0f} s of test wall time over {len(workers)} process(es) "
        f"({', '.join(f'{w} {s:.0f} s' for w, s in sorted(workers.items()))}); "
        f"of it XLA compile (or cache load) {compile_s:.0f} s "
        f"({compile_s / max(total, 1e-9):.0%}), tracing and lowering {trace_s:.0f} s "
        f"({trace_s / max(total, 1e-9):.0%}); persistent-cache hits saved {saved_s:.0f} s",
        "",
        f"{'wall s':>8} {'compile':>8} {'trace':>8} {'rest':>8}  file",
    ]
    for module, seconds in tests.most_common():
        c = by_kind["compile"][module]
        t = by_kind["trace"][module] + by_kind["lower"][module]
        lines.append(f"{seconds:8.1f} {c:8.1f} {t:8.1f} {seconds - c - t:8.1f}  {module}")
    n_compiles = sum(len(e["uses"]) for e in programs.values())
    lines += ["", f"simulation programs: {len(programs)} distinct, {n_compiles} compiles "
              f"({sum(e['xla'] for e in programs.values())} through XLA)",
              f"{'s':>7} {'n':>3} {'xla':>3}  program | files"]
    programs = {k: e for k, e in programs.items() if e["uses"]}  # a compile event with its PROGRAM row
    ordered = sorted(programs.items(), key=lambda kv: -sum(u[0] for u in kv[1]["uses"]))
    for _, e in ordered:
        files = sorted({u[1] for u in e["uses"]})
        lines.append(f"{sum(u[0] for u in e['uses']):7.1f} {len(e['uses']):3d} {e['xla']:3d}  {e['what']} "
                     f"{e['shape']} | {', '.join(files[:4])}{' ...' if len(files) > 4 else ''}")
    again = [(k, e) for k, e in ordered if e["xla"] > 1]
    lines += ["", f"programs XLA compiled more than once: {len(again)} "
              f"({sum(sum(sorted(u[0] for u in e['uses'])[:-1]) for _, e in again):.0f} s beyond the longest of each)"]
    for _, e in again:
        where = sorted({f"{u[1]}@{u[2]}" for u in e["uses"]})
        lines.append(f"  {e['xla']}x {e['what']} | {', '.join(where[:6])}")
    return "\n".join(lines)


if __name__ == "__main__":
    print(report(Path(sys.argv[1]) if len(sys.argv) > 1 else folder()))
