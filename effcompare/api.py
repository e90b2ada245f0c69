"""The Python API: what the command line does, as functions that return results in memory.

    import effcompare as ec
    run = ec.simulate("dc_pump", "static_loading", overrides={"pump.displacement": "14 cm^3/rev"})
    run.summary["fuel_g"], run.timeseries
    cmp = ec.compare(["dc_pump", "valve_hydrostatic"], ["static_loading", "short_loading"])
    sw = ec.size("dc_pump", ["static_loading"], grid={"pump.displacement": ("12 cm^3/rev", "24 cm^3/rev", 7)})
    sw.write("results/dc_size")

An architecture is a built-in name, a parameter file (.toml), a ``ParamSet`` or an architecture
object; a cycle is a built-in name, a cycle file, a measured log (``MAPPING.toml`` or
``LOG.csv::MAPPING.toml``), a ``Cycle`` or a pandas DataFrame with the cycle file's columns (its
name, source and mechanics from ``df.attrs``). Bad input raises ``effcompare.errors.InputError``
with the command line's message. Every result's ``write(dir)`` writes the command line's files.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Union

from .arguments import _grid_axes, _options, _ref_label, _weight_items

if TYPE_CHECKING:
    import jax
    import pandas as pd

    from .linear import Linearization
    from .solver import SolverOptions
    from .tuning import Tuning
    from .workday import Study

__all__ = ["Run", "Comparison", "Sweep", "simulate", "compare", "size", "list_architectures", "list_cycles",
           "parameters", "linearize", "Linearization", "study", "tune", "Tuning"]  # noqa: F822  (module __getattr__)

ArchitectureRef = Union[str, "os.PathLike[str]", Any]  # a name, a .toml file, a ParamSet or an architecture
CycleRef = Union[str, "os.PathLike[str]", Any]  # a name, a file, a log, a Cycle or a DataFrame


# ---------------------------------------------------------------------------- results
@dataclasses.dataclass(frozen=True)
class Comparison:
    """Architectures on cycles: ``summary`` (summary.csv, one row per architecture and cycle),
    ``timeseries[(architecture, cycle)]`` (the time-series files), ``mix`` (mix.csv with weights,
    else None) and ``manifest`` (manifest.json)."""

    summary: pd.DataFrame
    timeseries: Mapping[tuple[str, str], pd.DataFrame]
    mix: pd.DataFrame | None
    manifest: dict
    _rows: list = dataclasses.field(default_factory=list, repr=False, compare=False)
    _mix_rows: list | None = dataclasses.field(default=None, repr=False, compare=False)

    def write(self, dir: str | os.PathLike, overwrite: bool = False) -> Path:
        """summary.csv, timeseries/ARCH__CYCLE.csv, manifest.json, mix.csv with weights, and the report.

        Written into a folder beside ``dir`` and moved into place whole (effcompare.rundir); a
        ``dir`` that holds files is refused (InputError) unless ``overwrite``, which replaces it."""
        from . import cases as study
        from .names import file_name
        from .rundir import write_folder

        series = {f"{file_name(a)}__{file_name(c)}": frame for (a, c), frame in self.timeseries.items()}

        def write(out: Path) -> None:
            study.write_run(out, self.manifest, list(self._rows), series, self._mix_rows)
            _report(out)

        return write_folder(Path(dir), write, overwrite=overwrite)


@dataclasses.dataclass(frozen=True)
class Run:
    """One architecture on one cycle: ``summary`` (a Series of summary.csv's columns),
    ``timeseries`` (the time-series columns) and ``manifest``."""

    summary: pd.Series
    timeseries: pd.DataFrame
    manifest: dict
    _comparison: Comparison | None = dataclasses.field(repr=False, compare=False, default=None)

    def write(self, dir: str | os.PathLike, overwrite: bool = False) -> Path:
        """The files of ``effcompare simulate -o DIR`` (as ``Comparison.write``)."""
        assert self._comparison is not None
        return self._comparison.write(dir, overwrite)


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A design sweep: ``sweep`` (sweep.csv: one row per variant, swept parameters in SI),
    ``cycles`` (sweep_cycles.csv: each cycle's rows), ``recommended`` ({PATH: value in SI} of the
    feasible variant of least fuel; empty when none is feasible), ``recommendation`` (its details:
    parameters with units, margin, edge notes; None when none is feasible), ``refined`` (the
    gradient refinement, with ``refine=True``) and ``manifest``."""

    sweep: pd.DataFrame
    cycles: pd.DataFrame
    recommended: dict[str, float]
    recommendation: dict | None
    refined: dict | None
    manifest: dict
    _result: dict = dataclasses.field(default_factory=dict, repr=False, compare=False)

    def write(self, dir: str | os.PathLike, overwrite: bool = False) -> Path:
        """The files of ``effcompare size -o DIR`` (without its chunks/), as ``Comparison.write``."""
        from .rundir import write_folder
        from .sizing import write_sweep

        return write_folder(Path(dir), lambda out: write_sweep(out, self._result), overwrite=overwrite)


# ---------------------------------------------------------------------------- listing
def list_architectures() -> list[str]:
    """The registered architectures' names (built-ins and plug-ins)."""
    from .architectures.registry import names

    return list(names())


def list_cycles() -> list[str]:
    """The built-in duty cycles' names."""
    from .cycles import builtin_cycles

    return list(builtin_cycles())


def parameters(architecture: ArchitectureRef) -> pd.DataFrame:
    """Every parameter of an architecture: columns path, value (in ``unit``, as ``effcompare
    list`` shows it), unit, source; choices have their options as unit, data files 'file';
    ``range_low``, ``range_high`` (in ``unit``) and ``range_source`` for an uncertain value (NaN
    and '' otherwise; ``range_source`` alone, ``fixed: <reason>``, for an assumption held fixed)."""
    import pandas as pd

    from .architectures.registry import as_architecture
    from .units import from_si

    _, ps = as_architecture(architecture)
    nan = float("nan")
    rows: list[tuple] = [
        (k, p.value, p.unit, p.source, *((from_si(v, p.unit) for v in p.range_si) if p.range_si else (nan, nan)),
         p.range_source)
        for k, p in ps.params.items()
    ]
    rows += [(k, c.value, "(" + "|".join(c.options) + ")", c.source, nan, nan, "") for k, c in ps.choices.items()]
    rows += [(k, str(f.file), "file", f.source, nan, nan, "") for k, f in ps.files.items()]
    return pd.DataFrame(rows, columns=["path", "value", "unit", "source", "range_low", "range_high", "range_source"])


# ---------------------------------------------------------------------------- runs
def run_matrix(arch_refs: Sequence[ArchitectureRef], cycle_refs: Sequence[CycleRef], sets: Mapping[str, Any] | None,
               options: SolverOptions, weight_items: Iterable[str] | None = None, workers: int | str | None = 1,
               argv: Sequence[str] | None = None, baseline: str | None = None,
               max_cpu_hours: float | None = None) -> Comparison:
    """Every architecture on every cycle (what ``simulate`` and ``compare`` run): ``sets`` apply
    to the architectures that have the parameter (each key must belong to one of them);
    ``weight_items`` (``CYCLE=SHARE``) add the weighted mix; ``workers`` as ``--workers``;
    ``argv`` is the manifest's command line; ``baseline``: the architecture the savings columns
    are measured against (``cases.resolve_baseline``: default valve_hydrostatic when compared,
    "none" for none); ``max_cpu_hours``: the bound on the run's estimated CPU time
    (``--max-cpu-hours``; None: ``bounds.MAX_CPU_HOURS``, ``math.inf``: none). Progress goes to stderr."""
    import pandas as pd

    from . import cases as study
    from . import programs
    from .architectures.registry import as_architecture, build
    from .cases import LIMITATIONS
    from .cycles import as_cycle
    from .errors import InputError
    from .workers import workers as count_workers

    started = study.now_utc()
    since = programs.mark()
    sets = dict(sets or {})
    cycles = [as_cycle(c) for c in cycle_refs]
    cases: list = []
    for a in arch_refs:
        arch, ps = as_architecture(a)
        own = {k: v for k, v in sets.items() if k in ps.params or k in ps.choices}
        if own:
            ps = ps.with_overrides(own)
            arch = build(ps)
        # one architecture object for all its cycles: they share compilations and batches
        cases.extend(study.Case(ps.name, arch, ps, c) for c in cycles)
    if sets:
        used = {k for c in cases for k in sets if k in c.paramset.params or k in c.paramset.choices}
        unknown = [k for k in sets if k not in used]
        if unknown:
            from .params import _suggest

            allp = sorted({p for c in cases for p in c.paramset.params})
            raise InputError(
                f"key '{unknown[0]}': no such parameter for the selected architecture(s) "
                f"{', '.join(sorted({c.arch_label for c in cases}))}{_suggest(unknown[0], allp)}",
                file="--set",
                key=unknown[0],
            )
    spellings = {}
    for ref, case in zip(cycle_refs, cases, strict=False):  # the first architecture's cases, in cycle order
        if isinstance(ref, (str, os.PathLike)):
            spellings[os.fspath(ref)] = case.cycle.name
        spellings[case.cycle.name] = case.cycle.name
    weights = study.parse_weights(weight_items, spellings)  # None without weights; checked before running
    saving_baseline = study.resolve_baseline(baseline, [c.arch_label for c in cases])
    n_workers = count_workers(workers, len(cases))
    # bounded work, checked before the first simulation (effcompare/bounds.py): the series of a
    # long cycle are recorded at a coarser interval, and the whole must fit the memory there is
    from .bounds import check_memory, estimate_bytes, interval_note, recording_options

    longest = max(c.duration for c in cycles)
    requested = options.output_interval
    options = recording_options(options, longest)
    check_memory(estimate_bytes([(c.cycle.duration, c.cycle.time.size) for c in cases], options),
                 "run fewer or shorter cycles at a time (a log: a coarser resample_interval, or start/end), "
                 "or a coarser --output-interval")
    cpu = _check_cpu(cases, max_cpu_hours)
    rows, series = [], {}
    print(
        f"effcompare: {len(cases)} runs ({', '.join(sorted({c.arch_label for c in cases}))} on "
        f"{', '.join(c.name for c in cycles)}); the cycles of one architecture run in one batch ...",
        file=sys.stderr,
        flush=True,
    )
    for case, (row, frame, _) in zip(cases, study.simulate_cases(cases, options, n_workers), strict=False):
        print(f"effcompare: {case.arch_label} on {case.cycle.name} ({case.cycle.duration:.1f} s simulated)",
              file=sys.stderr)
        rows.append(row)
        series[(case.arch_label, case.cycle.name)] = frame
        print(
            f"  {row['status']:10s} shaft {row['shaft_energy_J'] / 1e3:8.2f} kJ  "
            f"actuator {row['actuator_work_J'] / 1e3:8.2f} kJ  fuel {row['fuel_g']:7.2f} g  "
            f"machine {row['machine_fuel_L_per_h']:6.2f} L/h  residual {row['balance_residual_rel']:+.2e}"
            + (f"  ({row['reason']})" if row["reason"] else ""),
            file=sys.stderr,
        )
    study.add_savings(rows, saving_baseline)
    extra: dict[str, Any] = {"limitations": LIMITATIONS, "saving_baseline": saving_baseline,
                             "programs": programs.summary(programs.events(since)), "cpu_estimate": cpu}
    filtered = [f"cycle {c.name}: {c.header['filtered']}" for c in cycles if "filtered" in c.header]
    if filtered:
        extra["notes"] = filtered
    note = interval_note(requested, options.output_interval, longest)
    mix = None
    if weights is not None:
        mix = study.weighted_mix_rows(rows, weights)
        study.add_savings(mix, saving_baseline)
        extra["weights"] = weights
        extra["mix_file"] = (
            "mix.csv: one row per architecture, cycle 'weighted_mix' = one working hour of the cycles in the shares "
            "of 'weights' (energies and fuel per hour, duration_s 3600)"
        )
        for r in mix:
            print(
                f"effcompare: {r['architecture']} on the weighted mix: steering fuel {r['fuel_L_per_h']:.3f} L/h, "
                f"machine {r['machine_fuel_L_per_h']:.2f} L/h ({r['status']})",
                file=sys.stderr,
            )
    argv = list(sys.argv if argv is None else argv)
    man = study.manifest(argv, cases, options, started, extra)
    if note:
        man["solver"]["output_interval_note"] = note
    columns = list(study.SUMMARY_COLUMNS + study.EXTRA_COLUMNS)
    return Comparison(
        summary=pd.DataFrame(rows, columns=columns),
        timeseries=series,
        mix=pd.DataFrame(mix, columns=list(study.MIX_COLUMNS)) if mix is not None else None,
        manifest=man,
        _rows=rows,
        _mix_rows=mix,
    )


def _check_cpu(cases: Sequence[Any], max_cpu_hours: float | None) -> dict[str, Any]:
    """The run's CPU-time estimate (effcompare/bounds.py) as the manifest keeps it; InputError
    when it exceeds ``max_cpu_hours`` (None: the default bound), before the first simulation."""
    from .bounds import MAX_CPU_HOURS, check_cpu_time, estimate_cpu_seconds, input_reversals
    from .errors import InputError

    bound = MAX_CPU_HOURS if max_cpu_hours is None else max_cpu_hours
    if isinstance(bound, bool) or not isinstance(bound, (int, float)) or not bound > 0:
        raise InputError(f"--max-cpu-hours {bound!r} is not allowed: it must be a number of hours > 0 (inf: no bound)",
                         key="--max-cpu-hours")
    reversals, rows = {}, {}
    for c in cases:
        cyc = c.cycle
        if cyc.name not in reversals:
            reversals[cyc.name] = input_reversals({"articulation_cmd": cyc.articulation_cmd,
                                                   "engine_speed": cyc.engine_speed, "speed": cyc.speed})
            rows[cyc.name] = cyc.time.size
    estimate = estimate_cpu_seconds([(c.arch.name, c.cycle.duration, c.cycle.time.size,
                                      reversals[c.cycle.name]) for c in cases])
    worst = max(reversals, key=lambda n: reversals[n] / rows[n])
    longest = max(cases, key=lambda c: c.cycle.duration).cycle
    how = ""
    # noise: a log (a cycle file has no mapping to filter it in). A clean manoeuvre turns back a
    # few times per cycle of it (a 20 s slalom in rows 1 s apart: 10 % of its rows); the raw shift
    # log at 100 Hz turns back at 68 % of its rows
    if reversals[worst] > 0.2 * rows[worst]:
        how = (f"low-pass the inputs (cycle '{worst}' turns back at {reversals[worst]:,} of its {rows[worst]:,} rows, "
               "sensor noise the steps resolve one by one: filter_hz = 2.0 in a log's mapping file), ")
    check_cpu_time(estimate, float(bound),
                   f"{how}run a part of the cycles (a log: start/end in its mapping file; the longest, "
                   f"'{longest.name}', lasts {longest.duration:.6g} s), or raise the bound with --max-cpu-hours")
    if estimate > 600:
        print(f"effcompare: the run is estimated at {estimate / 60:.0f} CPU-minutes (bound {float(bound):g} CPU-hours)",
              file=sys.stderr)
    return {"estimated_cpu_s": round(estimate, 1), "max_cpu_hours": float(bound),
            "input_reversals": reversals}


def _report(out_dir: Path) -> None:
    try:
        from .report import build_report
    except ImportError:  # report module not installed
        return
    build_report(out_dir)


def simulate(
    architecture: ArchitectureRef,
    cycle: CycleRef,
    overrides: Mapping[str, Any] | None = None,
    options: SolverOptions | Mapping[str, Any] | None = None,
    max_cpu_hours: float | None = None,
) -> Run:
    """One architecture on one cycle (``effcompare simulate``).

    ``overrides``: {PATH: value}, a string with a unit (``"14 cm^3/rev"``) or a number in the unit
    ``parameters()`` shows (as ``--set``). ``options``: a SolverOptions or a mapping of ``solver``
    ("adaptive" | "fixed"), ``rtol``, ``dt`` and other SolverOptions fields. ``max_cpu_hours``: the
    bound on the estimated CPU time (``--max-cpu-hours``; None: 1 hour, ``math.inf``: none).
    """
    argv = ["effcompare.simulate", _ref_label(architecture), _ref_label(cycle)]
    cmp = run_matrix([architecture], [cycle], overrides, _options(options), argv=argv, max_cpu_hours=max_cpu_hours)
    ((key, frame),) = cmp.timeseries.items()
    return Run(summary=cmp.summary.iloc[0], timeseries=frame, manifest=cmp.manifest, _comparison=cmp)


def compare(
    architectures: Sequence[ArchitectureRef] | None = None,
    cycles: Sequence[CycleRef] | None = None,
    overrides: Mapping[str, Any] | None = None,
    weights: Mapping[str, float] | None = None,
    *,
    options: SolverOptions | Mapping[str, Any] | None = None,
    workers: int | str = 1,
    baseline: str | None = None,
    max_cpu_hours: float | None = None,
) -> Comparison:
    """Every architecture on every cycle (``effcompare compare``); the cycles of one architecture
    run in one batch. ``baseline``: the architecture the savings columns are measured against
    (default valve_hydrostatic when it is compared; "none": no savings).

    ``architectures`` default to all, ``cycles`` to the command line's default cycles. Each
    override applies to the architectures that have the parameter. ``weights``: {cycle: share of
    a working hour} (unnamed cycles keep 1/n, then the shares are normalised), giving ``mix``.
    ``workers``: local processes for the batches (1: in this process; "auto": one per core; a
    script that uses more needs an ``if __name__ == "__main__":`` guard). ``max_cpu_hours`` as
    :func:`simulate`'s.
    """
    from .architectures.registry import names
    from .cases import default_cycles

    archs = list(architectures) if architectures else names()
    cycle_refs = list(cycles) if cycles else default_cycles()
    argv = ["effcompare.compare", *map(_ref_label, archs), *map(_ref_label, cycle_refs)]
    return run_matrix(archs, cycle_refs, overrides, _options(options), _weight_items(weights), workers, argv,
                      baseline, max_cpu_hours)


def size(
    architecture: ArchitectureRef,
    cycles: Sequence[CycleRef] | CycleRef,
    grid: Mapping[str, Any] | None = None,
    overrides: Mapping[str, Any] | None = None,
    weights: Mapping[str, float] | None = None,
    *,
    options: SolverOptions | Mapping[str, Any] | None = None,
    chunk: int = 256,
    workers: int | str = 1,
    scheduler: str | None = None,
    refine: bool = False,
    output: str | os.PathLike | None = None,
) -> Sweep:
    """A design sweep (``effcompare size``): the product of the grid's axes on every cycle.

    ``grid``: {PATH: values} or {PATH: (start, stop, num)}, values as strings with units or numbers
    in SI (as sweep.csv: displacements in m^3/rev); None: the architecture's sizing axes. With
    several cycles a design must satisfy each, and energies are per working hour of the mix in
    the shares ``weights`` ({cycle: share}). ``chunk``, ``workers``, ``scheduler`` and ``refine``
    as on the command line. ``output``: a folder that keeps the chunks (a rerun resumes from
    them) and gets the sweep's files; None: nothing is written until ``write``.
    """
    from .architectures.registry import as_architecture, build

    if isinstance(cycles, (str, os.PathLike)) or not isinstance(cycles, Sequence):
        cycles = [cycles]
    axes = None
    if grid:
        _, ps = as_architecture(architecture)
        if overrides:
            ps = ps.with_overrides(dict(overrides))
            build(ps)
        axes = _grid_axes(grid, ps)
    solver = {k: v for k, v in dataclasses.asdict(_options(options, record=False)).items() if k != "record"}
    from .sizing import size as run_size

    argv = ["effcompare.size", _ref_label(architecture), *map(_ref_label, cycles)]
    result = run_size(
        architecture,
        list(cycles),
        axes,
        dict(overrides or {}),
        _weight_items(weights),
        solver,
        chunk=chunk,
        n_workers=workers,
        scheduler=scheduler,
        refine_best=refine,
        out_dir=Path(output) if output is not None else None,
        argv=argv,
    )
    best = result["best"]
    return Sweep(
        sweep=result["frame"],
        cycles=result["detail"],
        recommended=dict(best["parameters_si"]) if best else {},
        recommendation={k: v for k, v in best.items() if not k.startswith("_")} if best else None,
        refined=result["refined"],
        manifest=result["manifest"],
        _result=result,
    )


def linearize(
    architecture: ArchitectureRef,
    speed_kmh: float = 0.0,
    articulation_deg: float = 0.0,
    engine_speed_rpm: float | None = None,
    *,
    cycle: CycleRef | None = None,
    at: float | None = None,
    overrides: Mapping[str, Any] | None = None,
    argv: Sequence[str] | None = None,
) -> Linearization:
    """The linear model at an operating point (``effcompare linearize``; effcompare/linear.py).

    Held command (no ``cycle``): the equilibrium at ``articulation_deg`` held, ``speed_kmh``
    (0: the standstill 1-DOF mechanics, else the travelling 3-DOF) and ``engine_speed_rpm``
    (default 1500 rpm), by Newton on dx/dt = 0. With ``cycle`` and ``at`` [s]: the state of the
    cycle's simulation at that time, with the cycle's inputs there (``engine_speed_rpm`` and
    the other held values do not apply). ``overrides`` as ``--set``. Returns a Linearization:
    ``A, B, C, D, state_names, input_names, output_names, eigenvalues``, ``to_statespace()``,
    ``write(dir)``.
    """
    import numpy as np

    from . import cases
    from . import linear as lin
    from .architectures.registry import as_architecture, build
    from .cycles import BOUNDS
    from .errors import InputError
    from .mechanics import MODELS, Inputs
    from .solver import CycleArrays, SolverOptions, inputs_at, run

    started = cases.now_utc()
    if cycle is None and at is not None:
        raise InputError("--at needs a cycle (-c CYCLE): it is a time in that cycle's run", key="--at")
    if cycle is not None:
        if at is None:
            raise InputError("a cycle (-c) needs --at TIME_S: the time of the run to linearise at", key="--at")
        case = cases.resolve_case(architecture, cycle, dict(overrides or {}))
        arch, ps, mech, cyc = case.arch, case.paramset, case.mechanics, case.cycle
        t = float(at)
        if not (math.isfinite(t) and 0.0 <= t <= cyc.duration):
            raise InputError(f"--at {at!r} is not allowed: it must lie within the cycle '{cyc.name}', "
                             f"0 to {cyc.duration:g} s", key="--at")
        p = ps.tree()
        table = CycleArrays.from_cycle(cyc)
        base = inputs_at(table, jnp_scalar(t), p, mech)
        if t > 0.0:
            x_at, omega_at = _state_at(arch, mech, p, cyc, t, run, SolverOptions(record=False))
            if omega_at is not None:  # the governed engine: the pumps turn at its actual speed there
                base = base._replace(engine_speed=jnp_scalar(omega_at))
        else:
            x_at = np.concatenate([np.asarray(arch.initial_state(p, base, base.articulation_cmd)),
                                   np.asarray(mech.initial(p, base))])
        u0 = np.array([np.degrees(float(base.articulation_cmd)), np.degrees(float(base.articulation_cmd_rate)),
                       float(base.speed) * 3.6, float(base.engine_speed) * 30.0 / math.pi])
        desc = f"{cyc.name} at {t:g} s"
        steady = False
    else:
        arch, ps = as_architecture(architecture)
        if overrides:
            ps = ps.with_overrides(dict(overrides))
            arch = build(ps)
        rpm = 1500.0 if engine_speed_rpm is None else engine_speed_rpm
        for key, v, bounds in (("--speed", speed_kmh, BOUNDS["speed_kmh"]),
                               ("--articulation", articulation_deg, BOUNDS["articulation_cmd_deg"]),
                               ("--engine-speed", rpm, BOUNDS["engine_speed_rpm"])):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and bounds[0] <= v <= bounds[1]):
                raise InputError(f"{key} {v!r} is not allowed: it must be a number from {bounds[0]:g} to "
                                 f"{bounds[1]:g}", key=key)
        mech = MODELS["one_dof"] if speed_kmh == 0 else MODELS["three_dof"]
        p = ps.tree()
        z = jnp_scalar(0.0)
        speed = jnp_scalar(speed_kmh / 3.6)
        base = Inputs(t=z, articulation_cmd=jnp_scalar(math.radians(articulation_deg)), articulation_cmd_rate=z,
                      speed=speed, acceleration=z, engine_speed=jnp_scalar(rpm * math.pi / 30.0), base_torque=z,
                      tire_friction=mech.default_friction(p, speed, 0), mechanics=0)
        x_at = np.concatenate([np.asarray(arch.initial_state(p, base, base.articulation_cmd)),
                               np.asarray(mech.initial(p, base))])
        u0 = np.array([float(articulation_deg), 0.0, float(speed_kmh), float(rpm)])
        desc = (f"{'standstill' if speed_kmh == 0 else f'{speed_kmh:g} km/h'}, articulation held at "
                f"{articulation_deg:g} deg, {rpm:g} rpm")
        steady = True
    window = float(np.asarray(p["control.rate_window"])) if "control.rate_window" in p else None
    description = {"architecture": ps.name, "mechanics": mech.name, "description": desc, "rate_window_s": window}
    result = lin.linearize_at(arch, mech, p, base, u0, x_at, steady=steady, description=description)
    manifest = {
        "command_line": list(argv) if argv is not None else ["effcompare.linearize", _ref_label(architecture)],
        "effcompare_version": _version(),
        "git_commit": cases.git_commit(),
        "started": started,
        "finished": cases.now_utc(),
        "operating_point": {**result.operating_point, "residual_1_s": result.residual,
                            "inputs": dict(zip(result.input_names, map(float, result.u0), strict=True))},
        "parameters_si": {ps.name: ps.resolved_si()},
    }
    return dataclasses.replace(result, manifest=manifest)


def jnp_scalar(v: float) -> jax.Array:
    import jax.numpy as jnp

    return jnp.asarray(float(v))


def _version() -> str:
    from . import __version__

    return __version__


def _state_at(arch, mech, p, cyc, t: float, run, options):
    """The model state of the cycle's run at time ``t`` (0 < t <= duration) and the governed
    engine's speed there [rad/s] (None with a prescribed speed): the run of the cycle cut at ``t``
    (its rows before ``t`` and one interpolated at ``t``), final state."""
    import numpy as np

    from .errors import RunError

    tt = cyc.time - cyc.time[0]
    keep = tt < t - 1e-12
    cols = {}
    for name in ("articulation_cmd", "speed", "engine_speed", "base_torque", "tire_friction"):
        v = np.asarray(getattr(cyc, name), dtype=float)
        cols[name] = np.append(v[keep], np.interp(t, tt, v))
    cut = dataclasses.replace(cyc, time=np.append(tt[keep], t), **cols)
    out = run(arch, mech, p, cut, options)
    x = np.asarray(out["final_state"], dtype=float)
    if not (bool(out["finite"]) and np.all(np.isfinite(x))):
        raise RunError(f"the run of '{cyc.name}' did not reach {t:g} s (solver stalled or non-finite state)")
    omega = out.get("engine_speed_end")
    return x, (float(np.asarray(omega)) if omega is not None else None)


def study(
    architectures: Sequence[ArchitectureRef] | None = None,
    cycles: Sequence[CycleRef] | None = None,
    weights: Mapping[str, float] | None = None,
    baseline: ArchitectureRef = "valve_hydrostatic",
    overrides: Mapping[str, Any] | None = None,
    samples: int | None = None,
    **kw: Any,
) -> Study:
    """The working-day study (``effcompare study``, effcompare/workday.py): each architecture
    sized on the cycles (default: the working cycles short_loading and load_and_carry), its
    saving of the machine's fuel against ``baseline`` per working hour, the 5-95 % band over
    ``samples`` joint samples of the uncertain parameters (default ``workday.DEFAULT_SAMPLES``)
    and the saving's sensitivity to each. ``kw``: ``grids``, ``options``, ``seed``, ``batch``,
    ``min_margin`` (workday.study). Returns a ``Study``: ``table`` (study.csv), ``sensitivity``
    (sensitivity.csv), ``summary``, ``mix``, ``samples``, ``sweeps``, ``standby``, ``manifest``,
    ``write(dir)``."""
    from . import workday

    argv = ["effcompare.study", *map(_ref_label, architectures or []), *map(_ref_label, cycles or [])]
    return workday.study(architectures, cycles, weights, baseline, overrides,
                         workday.DEFAULT_SAMPLES if samples is None else samples, argv=argv, **kw)

def tune(
    architecture: ArchitectureRef,
    cycles: Sequence[CycleRef],
    overrides: Mapping[str, Any] | None = None,
    weights: Mapping[str, float] | None = None,
    **options: Any,
) -> Tuning:
    """Tune an architecture's controller gains on ``cycles`` (``effcompare tune``): the
    ``Architecture.tunable`` parameters minimising the weighted, normalised tracking error,
    overshoot and shaft energy within the declared limits, by gradients through the fixed-step
    simulation, checked with the adaptive solver. ``weights``: {"tracking" | "overshoot" |
    "energy": weight} (default 1 each); ``options``: ``parameters`` (paths, default all tunable),
    ``maxiter``, ``penalty``, ``span``, ``dt``, ``gradient`` (effcompare/tuning.py). Returns a
    ``Tuning``: ``parameters``, ``objective``, ``paramset``, ``write(dir)`` (tuned.toml and the rest)."""
    from .tuning import tune as _tune

    argv = ["effcompare.tune", _ref_label(architecture), *map(_ref_label, cycles)]
    return _tune(architecture, cycles, overrides, weights, argv=options.pop("argv", argv), **options)


def __getattr__(name: str):
    if name == "Study":
        from .workday import Study

        return Study
    if name == "Tuning":
        from .tuning import Tuning

        return Tuning
    if name == "Linearization":
        from .linear import Linearization

        return Linearization
    raise AttributeError(f"module 'effcompare.api' has no attribute {name!r}")
