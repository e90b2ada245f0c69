"""One compiled program per structure: architectures and mechanics are static arguments of jit that
hash and compare by what the program holds as constants (architectures/base.py, params.BuildView),
so cases, overrides, sweep chunks and cycles of one shape share a program, and a different choice,
file or build-time constant gets its own."""

from __future__ import annotations

import dataclasses
import functools

import jax
import numpy as np
import pytest

from effcompare import cases as study
from effcompare import solver
from effcompare.architectures.dc_pump import DCPump
from effcompare.architectures.registry import build, resolve_architecture
from effcompare.cycles import resolve_cycle
from effcompare.mechanics import MODELS, UNION, Standstill, Travelling, Union
from effcompare.params import FileParam, StaticReadError
from effcompare.solver import CycleArrays, SolverOptions, program_grid


@pytest.fixture
def traces(monkeypatch):
    """A counter of the simulation programs traced while a test runs (solver._traced calls
    the module's ``simulate`` once per trace)."""
    count = {"n": 0}
    plain = solver.simulate

    def counted(*args):
        count["n"] += 1
        return plain(*args)

    monkeypatch.setattr(solver, "simulate", counted)
    return count


def test_equal_structure_is_equal_and_hashes_alike():
    a, ps = resolve_architecture("dc_pump")
    b, _ = resolve_architecture("dc_pump")
    assert a is not b and a == b and hash(a) == hash(b)
    # traced values only: the same architecture
    for sets in ({"pump.displacement": "20 cm^3/rev"},
                 {"charge_pump.displacement": "5 cm^3/rev", "relief.cracking": "200 bar"}):
        c = study.resolve_case("dc_pump", "static_loading", sets).arch
        assert c == a and hash(c) == hash(a), sets
    e, _ = resolve_architecture("electric")
    assert study.resolve_case("electric", "static_loading", {"motor.resistance": "0.1 ohm"}).arch == e
    assert e != a and resolve_architecture("valve_hydrostatic")[0] != a
    # mechanics: one model, whichever object
    assert Standstill() == MODELS["one_dof"] and hash(Standstill()) == hash(MODELS["one_dof"])
    assert Union() == UNION and Standstill() != Travelling()


def test_a_choice_a_file_or_a_build_time_constant_is_another_structure(tmp_path):
    a, ps = resolve_architecture("dc_pump")
    assert ps.choice("cylinder.arrangement") == "single"
    other = study.resolve_case("dc_pump", "static_loading", {"cylinder.arrangement": "cross_connected_pair"}).arch
    assert other != a
    assert study.resolve_case("dc_pump", "static_loading", {"engine.model": "willans"}).arch != a
    # files by content: a copy elsewhere is the same design, an edited one is not
    src = ps.files["pump.loss_map"].file
    same, edited = tmp_path / "same.csv", tmp_path / "edited.csv"
    same.write_bytes(src.read_bytes())
    edited.write_text("# edited: one more header line\n" + src.read_text())

    def with_map(path):
        files = {**ps.files, "pump.loss_map": FileParam("pump.loss_map", path, "test")}
        return build(dataclasses.replace(ps, files=files))

    assert with_map(same) == a and with_map(edited) != a
    # electric reads numerics.current_limit_sharpness as a Python number when it is built
    e, eps = resolve_architecture("electric")
    assert ("parameter", "numerics.current_limit_sharpness") in e.paramset.static_reads()
    assert study.resolve_case("electric", "static_loading", {"numerics.current_limit_sharpness": "8"}).arch != e


class _PeekingAtBuild(DCPump):
    """Reads a sizing parameter as a constant when built: part of its key."""

    def __init__(self, paramset):
        super().__init__(paramset)
        self.constant_displacement = paramset.value("pump.displacement")


class _PeekingWhileTraced(DCPump):
    """Reads a sizing parameter from its parameter set inside the traced program: refused."""

    def evaluate(self, x, phi, phi_dot, inp, p):
        self.paramset.value("pump.displacement")
        return super().evaluate(x, phi, phi_dot, inp, p)


def test_numeric_reads_are_in_the_key_or_refused_while_tracing():
    _, ps = resolve_architecture("dc_pump")
    bigger = ps.with_overrides({"pump.displacement": "20 cm^3/rev"})
    assert _PeekingAtBuild(ps) == _PeekingAtBuild(ps) and _PeekingAtBuild(ps) != _PeekingAtBuild(bigger)
    assert _PeekingWhileTraced(ps) == _PeekingWhileTraced(bigger)  # the read comes too late for the key ...
    arch = _PeekingWhileTraced(ps)
    assert arch.paramset.value("pump.displacement") == ps.value("pump.displacement")  # ... host-side it is fine
    cyc = resolve_cycle("static_loading")
    opts = SolverOptions(record=False)
    fn = functools.partial(solver._traced, arch, MODELS[cyc.mechanics], opts, *program_grid(opts, cyc.duration))
    with pytest.raises(StaticReadError, match=r"p\.pump\.displacement"):  # ... and refused in the program
        jax.eval_shape(fn, ps.tree(), CycleArrays.from_cycle(cyc))


def test_overrides_share_one_program_with_the_results_of_their_own(run_case, traces):
    """Two cases of one design that differ in traced values (``--set``): the second runs the first's
    compiled program (padded to its size class, ``CycleArrays.for_program``, ``program_grid``), and
    gets what a program compiled for its own architecture object and the cycle's exact shape gives."""
    # run (not the fixture's cached result): the program is in the in-process cache right now, even
    # when the tests before this one compiled more programs than the cache holds
    study.simulate_case(study.resolve_case("dc_pump", "lane_change_20kmh"))
    before, misses = traces["n"], solver._program.cache_info().misses
    row, ts, out = run_case("dc_pump", "lane_change_20kmh", pump__displacement="20 cm^3/rev")
    assert traces["n"] == before and solver._program.cache_info().misses == misses
    assert row["status"] == "ok"
    # the identity-keyed path: a program jitted for this case's own architecture object, on the
    # cycle's own rows and output samples
    case = study.resolve_case("dc_pump", "lane_change_20kmh", {"pump.displacement": "20 cm^3/rev"})
    opts = SolverOptions().for_batch(1)
    n_out, per, _ = opts.grid(case.cycle.duration)
    assert program_grid(opts, case.cycle.duration) != (n_out, per)  # the shared program holds more samples
    own = solver.jit(functools.partial(solver._traced, case.arch, case.mechanics, opts, n_out, per))
    ref = jax.tree_util.tree_map(np.asarray, own(case.paramset.tree(), CycleArrays.from_cycle(case.cycle)))
    for k, v in ref["integrals"].items():
        np.testing.assert_array_equal(out["integrals"][k], v, err_msg=k)
    for k in ("steps", "rejected"):
        np.testing.assert_array_equal(out["solver"][k], ref["solver"][k], err_msg=k)
    assert set(out["series"]) == set(ref["series"]) and len(ts) == n_out + 1
    for k, v in ref["series"].items():
        np.testing.assert_array_equal(out["series"][k], v, err_msg=k)
    np.testing.assert_array_equal(out["final_state"], ref["final_state"])


def test_tolerances_are_arguments_of_the_program(run_case, traces):
    """Adaptive tolerances and step limits are traced arguments (``SolverOptions.program_options``):
    a run at tighter tolerances, a shorter longest step and a smaller first step runs the default
    run's program, and the values take effect (more steps: the recorded run lands on its 100 Hz samples either way)."""
    # run (not the fixture's cached result): the program is in the in-process cache right now
    default, _, raw = study.simulate_case(study.resolve_case("dc_pump", "lane_change_20kmh"))
    before = traces["n"]
    opts = SolverOptions(rtol=1e-5, atol=1e-5, max_step=0.004, dt=1e-5)  # shorter than a sample
    assert opts.program_options() == SolverOptions().program_options()
    assert SolverOptions(method="fixed", dt=1e-3).program_options() == SolverOptions(method="fixed", dt=1e-3)
    # landing on the output samples too (tests/test_vectorized.py runs both on one program)
    assert (SolverOptions(record=False, land_on_samples=True).program_options()
            == SolverOptions(record=False).program_options())
    tight, _, raw_tight = run_case("dc_pump", "lane_change_20kmh", solver=dataclasses.asdict(opts))
    assert traces["n"] == before
    assert tight["status"] == "ok" and tight["solver_steps"] > 1.5 * default["solver_steps"]
    assert float(raw_tight["solver"]["max_step"]) <= 0.004 + 1e-12 < 0.01 - 1e-12 <= float(raw["solver"]["max_step"])
    assert float(raw_tight["solver"]["min_step"]) <= 1e-5 + 1e-15  # the first step


def test_cycles_of_one_shape_share_a_program():
    """The program depends on the cycle's size class (rows, row-lookup bins, with time series the
    output samples: ``program_rows``, ``program_grid``), not its values: the three 701-row
    cycles of 14 s run on one sweep program, and so do shorter cycles of other lengths."""
    arch, _ = resolve_architecture("dc_pump")
    opts = SolverOptions(record=False).for_batch(256)
    cycles = [resolve_cycle(n) for n in ("steady_cornering_10kmh", "steady_cornering_20kmh", "steady_turn_16kmh")]
    lane = resolve_cycle("lane_change_20kmh")  # another duration and row count
    assert {c.mechanics for c in cycles + [lane]} == {"three_dof"}
    assert program_grid(opts, lane.duration) == program_grid(opts, cycles[0].duration) == (1, 1)
    fns = {id(solver._compiled(arch, MODELS[c.mechanics], opts, *program_grid(opts, c.duration), True))
           for c in cycles}
    assert len(fns) == 1
    shapes = {tuple((jax.tree_util.tree_structure(a), tuple(np.shape(x) for x in jax.tree_util.tree_leaves(a))))
              for a in (CycleArrays.for_program(c) for c in cycles)}
    assert len(shapes) == 1  # solver.executable's key: the same jitted function, treedef and shapes
    # padded to a size class: with time series too, static_loading (317 rows, 11.2 s) and the
    # lane change (155 rows, 8 s) need programs of the same shapes
    rec = SolverOptions()
    static = resolve_cycle("static_loading")
    assert program_grid(rec, lane.duration) == program_grid(rec, static.duration)
    assert jax.tree_util.tree_map(np.shape, CycleArrays.for_program(lane)) == jax.tree_util.tree_map(
        np.shape, CycleArrays.for_program(static))


def test_a_program_in_use_keeps_its_object_while_others_come_and_go():
    """A program used again and again (``_compiled``) stays the same object while more programs
    than ``_program``'s cache holds are made in between, so a run at other tolerances finds its
    compiled executable instead of tracing it again under a new object. No tracing here: making
    a program only wraps the function."""
    arch, _ = resolve_architecture("dc_pump")
    mech = MODELS["one_dof"]
    opts = SolverOptions().for_batch(1)
    first = solver._compiled(arch, mech, opts, 2048, 1, False).program
    for i in range(2 * solver._program.cache_info().maxsize):
        solver._program(arch, mech, opts.program_options(), 4096 + i, 1, False)  # others come and go
        assert solver._compiled(arch, mech, opts, 2048, 1, False).program is first
    tight = SolverOptions(rtol=1e-5, atol=1e-5).for_batch(1)
    assert solver._compiled(arch, mech, tight, 2048, 1, False).program is first
