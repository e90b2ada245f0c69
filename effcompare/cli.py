"""Command line: ``effcompare list | simulate | compare | size | params | report`` (see the results contract).

Exit status: 0 done; 1 the run itself failed; 2 bad input (one sentence, no traceback).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from .errors import InputError, RunError, short

DEFAULT_CYCLES = ("static_loading", "lane_change_20kmh", "short_loading")

LIMITATIONS = [
    "Losses of the DC pump come from a synthetic loss map (architectures/data/pump_loss_map_18cc.csv, "
    "generated from a Wilson/McCandlish-Dorey model): its shape is typical of an 18 cm^3/rev axial piston "
    "unit but it is not a measured map.",
    "Numbers marked 'assumption' in the parameter tables were chosen by engineering judgement where the "
    "reference study gives none; tire, friction and relief values set the absolute pressures and energies.",
    "Fuel comes from a synthetic BSFC map of a 55 kW diesel (architectures/data/engine_bsfc_map_55kw.csv, "
    "min 223 g/kWh, anchored to the Kubota V3307-DI-T figures; engine.model = willans is the alternative), "
    "not a measured map; steering fuel is the marginal fuel at the cycle's engine speed and base torque, "
    "and the cycles' base torques (traction, lifting) are assumptions stated in each cycle file.",
    "Mechanics: 1-DOF standstill (rear frame fixed) or 3-DOF travelling at a prescribed speed with linear "
    "tires bounded by friction; no roll, no load transfer, no tire relaxation length.",
    "Hydraulic temperature, bulk modulus and viscosity are constant over the cycle.",
]


def _parse_sets(items):
    out = {}
    for item in items or []:
        if "=" not in item:
            raise InputError(
                f"--set '{item}' is not of the form PATH=VALUE (e.g. pump.displacement=\"22 cm^3/rev\")", key="--set"
            )
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def _whole_number(text: str, key: str) -> int:
    """A count as an option takes it ("1000000", "1e6"): InputError unless a whole number >= 1."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (value >= 1 and value.is_integer()):
        raise InputError(f"{key} {text!r} is not allowed: it must be a whole number >= 1", key=key)
    return int(value)


def _builtin_default_cycles():
    from .cycles import builtin_cycles

    have = builtin_cycles()
    return [c for c in DEFAULT_CYCLES if c in have]


def _run_cases(args, arch_refs, cycle_refs, sets, command, weight_items=None):
    from . import cases as study
    from .api import run_matrix
    from .rundir import claimed
    from .solver import solver_options

    options = solver_options(args)
    n_workers = args.workers if hasattr(args, "workers") else 1
    out_dir = Path(args.output) if args.output else study.new_output_dir(command)
    with claimed(out_dir, overwrite=args.overwrite):  # checked and locked before the first simulation
        result = run_matrix(arch_refs, cycle_refs, sets, options, weight_items, n_workers, sys.argv)
        result.write(out_dir, overwrite=args.overwrite)
    print(str(out_dir))
    return result._rows


def cmd_list(args):
    from .architectures.registry import default_params_file, names, resolve_architecture
    from .cycles import builtin_cycles, load_cycle

    print("Architectures:")
    for n in names():
        arch, ps = resolve_architecture(n)
        print(f"  {n:20s} {arch.description}  [{default_params_file(n).name}]")
    print("\nDuty cycles:")
    for name, cycle_file in builtin_cycles().items():
        d = load_cycle(cycle_file).describe()
        print(
            f"  {name:24s} {d['duration_s']:6.1f} s  speed {d['speed_kmh'][0]:.1f}..{d['speed_kmh'][1]:.1f} km/h  "
            f"articulation {d['articulation_deg'][0]:.0f}..{d['articulation_deg'][1]:.0f} deg  "
            f"engine {d['engine_rpm'][0]:.0f}..{d['engine_rpm'][1]:.0f} rpm  {d['mechanics']}"
        )
        print(f"  {'':24s} source: {d['source']}")
    print("  (a measured log: -c MAPPING.toml, or -c LOG.csv::MAPPING.toml; see effcompare/logs.py)")
    for n in names():
        if args.architecture and n not in args.architecture:
            continue
        arch, ps = resolve_architecture(n)
        print(f"\nParameters of {n} (PATH  default unit  source):")
        for path, prm in ps.params.items():
            print(f"  {path:40s} {prm.value:>12g} {prm.unit:14s} {prm.source}")
        for path, c in ps.choices.items():
            print(f"  {path:40s} {c.value:>12s} {'(' + '|'.join(c.options) + ')':14s} {c.source}")
        for path, f in ps.files.items():
            print(f"  {path:40s} {f.file.name:>12s} {'file':14s} {f.source}")
        from .limits import describe

        print(f"\nLimits of {n} (NAME  feasible when):")
        for lim in describe(arch.all_limits, ps):
            print(f"  {lim['name']:20s} {lim['text']}")
        if arch.sizing_axes:
            print(f"\nSizing axes of {n} (size's default grid, times the value above):")
            for ax in arch.sizing_axes:
                print(f"  {ax.path:40s} {ax.low:g}..{ax.high:g} x, {ax.num} points  {ax.note}")
    return 0


def cmd_simulate(args):
    rows = _run_cases(args, [args.architecture], [args.cycle], _parse_sets(args.set), "simulate")
    return 1 if any(r["status"] == "failed" for r in rows) else 0


def cmd_compare(args):
    from .architectures.registry import names

    archs = args.architecture or names()
    cycles = args.cycle or _builtin_default_cycles()
    rows = _run_cases(args, archs, cycles, _parse_sets(args.set), "compare", args.weight)
    return 1 if rows and all(r["status"] == "failed" for r in rows) else 0


def cmd_params(args: argparse.Namespace) -> int:
    """A self-contained, editable parameter file of an architecture (includes merged, units and
    sources kept, data files by absolute path), with --set applied."""
    from .architectures.registry import as_architecture
    from .cases import atomic_write_text
    from .params import param_file_text
    from .rundir import _nearest_existing

    out = Path(args.output)
    if out.suffix.lower() != ".toml":
        raise InputError("-o must name a .toml file (the parameter file to write)", file=str(out), key="-o")
    if out.is_dir():
        raise InputError("-o names a folder: give the .toml file to write", file=str(out), key="-o")
    if out.exists() and not args.overwrite:
        raise InputError("-o already exists: give another file, or --overwrite to replace it", file=str(out), key="-o")
    base = _nearest_existing(out.parent)
    if not base.is_dir():
        raise InputError(f"-o cannot be created: {base} is a file, not a folder", file=str(out), key="-o")
    _, ps = as_architecture(args.architecture)
    sets = _parse_sets(args.set)
    if sets:
        ps = ps.with_overrides(sets)
    atomic_write_text(out, param_file_text(ps))
    print(str(out))
    return 0


def cmd_report(args):
    d = Path(args.dir)
    if not d.is_dir():
        raise InputError("is not a results folder (expected manifest.json and summary.csv in it)", file=str(d))
    if (d / "sweep.csv").exists():
        from .report.sweep import build_sweep_report as build_report
    else:
        from .report import build_report

    out = build_report(d)
    print(out["report_html"])
    return 0


def cmd_size(args):
    import dataclasses

    from .sizing import size
    from .solver import solver_options

    sets = {}
    for item in args.set or []:
        if "=" not in item:
            raise InputError(f"--set '{item}' is not of the form PATH=VALUE", key="--set")
        k, v = item.split("=", 1)
        sets[k.strip()] = v.strip()
    solver = {k: v for k, v in dataclasses.asdict(solver_options(args, record=False)).items() if k != "record"}
    out_dir = Path(args.output) if args.output else None
    result = size(args.architecture, list(args.cycle), list(args.grid or []), sets, list(args.weight or []), solver,
                  chunk=args.chunk, n_workers=args.workers, scheduler=args.scheduler, refine_best=args.refine,
                  out_dir=out_dir, new_dir=out_dir is None, overwrite=args.overwrite, argv=sys.argv,
                  max_variants=_whole_number(args.max_variants, "--max-variants"))
    print(str(result["out_dir"]))
    return 0


class _Parser(argparse.ArgumentParser):
    """argparse with a usage error as one line, as every other bad input (exit 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {short(message, 400)} (see '{self.prog} --help')\n")


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(
        prog="effcompare", description="Energy-efficiency comparison of wheel-loader steering architectures."
    )
    sub = ap.add_subparsers(dest="command", required=True)
    p = sub.add_parser("list", help="architectures, duty cycles, every parameter path with unit, default and source")
    p.add_argument("-a", "--architecture", action="append", help="only this architecture's parameters")
    p.set_defaults(func=cmd_list)

    def common(p):
        p.add_argument(
            "--set",
            action="append",
            metavar="PATH=VALUE",
            help='override a parameter, e.g. pump.displacement="22 cm^3/rev"',
        )
        p.add_argument("-o", "--output", metavar="DIR", help="output folder (default: a new folder under results/)")
        p.add_argument("--overwrite", action="store_true",
                       help="replace an -o folder that already holds files (whole, when the run is done)")
        p.add_argument("--solver", choices=("adaptive", "fixed"), default="adaptive",
                       help="RODAS4 with error control (default) or ROS2 at a fixed step --dt")
        p.add_argument("--rtol", type=float, default=None,
                       help="adaptive: relative (and scaled absolute) tolerance (default 1e-3)")
        p.add_argument("--dt", type=float, default=None,
                       help="fixed: the integrator step [s]; adaptive: the first step (default 5e-4)")
        p.add_argument("--output-interval", type=float, default=None, metavar="SECONDS",
                       help="time-series sample spacing [s] (default 0.01; a cycle longer than 262,144 samples is "
                       "recorded at the coarser interval that fits, stated in the manifest)")

    p = sub.add_parser("simulate", help="one architecture on one cycle")
    p.add_argument("-a", "--architecture", required=True)
    p.add_argument(
        "-c",
        "--cycle",
        required=True,
        help="a built-in cycle, a cycle file, or a measured log: MAPPING.toml or LOG.csv::MAPPING.toml",
    )
    common(p)
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser(
        "compare", help="architecture x cycle matrix (default: every architecture on the default cycles)"
    )
    p.add_argument("-a", "--architecture", action="append")
    p.add_argument(
        "-c",
        "--cycle",
        action="append",
        help="a built-in cycle, a cycle file, or a measured log: MAPPING.toml or LOG.csv::MAPPING.toml",
    )
    p.add_argument(
        "--weight",
        action="append",
        metavar="CYCLE=SHARE",
        help="share of a working hour per cycle (as size: unnamed cycles keep 1/n, shares are normalised); "
        "writes mix.csv with a 'weighted_mix' row per architecture",
    )
    p.add_argument(
        "--workers",
        default="auto",
        metavar="N|auto",
        help="local worker processes for the batches (one per architecture) side by side "
        "(default auto: one per available core; 1 runs in this process)",
    )
    common(p)
    p.set_defaults(func=cmd_compare)
    p = sub.add_parser("size", help="design sweep over a grid of parameters")
    p.add_argument("-a", "--architecture", required=True)
    p.add_argument("-c", "--cycle", action="append", required=True)
    p.add_argument(
        "--grid",
        action="append",
        metavar="PATH=START:STOP:NUM",
        help="a swept parameter (repeat for more axes); default: the architecture's sizing axes "
        "(as 'effcompare list' shows them) around its parameter file's values",
    )
    p.add_argument("--weight", action="append", metavar="CYCLE=SHARE", help="share of a working hour per cycle")
    p.add_argument("--chunk", type=int, default=256, help="variants per vmapped batch (>= 1)")
    p.add_argument("--max-variants", default="1000000", metavar="N",
                   help="refuse a grid of more variants than N before anything runs (default 1e6)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address (default: in-process)")
    p.add_argument(
        "--workers",
        default="auto",
        metavar="N|auto",
        help="local worker processes that run chunks side by side (default auto: one per available core "
        "that the CPU devices leave, at most one per chunk; each chunk is split over the process's devices, "
        "one per core by default, so auto is one process; 1 runs in this process)",
    )
    p.add_argument(
        "--refine", action="store_true", help="refine the best grid point by gradients through the simulation"
    )
    common(p)
    p.set_defaults(func=cmd_size)
    p = sub.add_parser("params", help="a self-contained, editable copy of an architecture's parameters")
    p.add_argument("architecture", metavar="ARCH", help="a built-in architecture or a parameter file")
    p.add_argument("-o", "--output", required=True, metavar="FILE.toml", help="the parameter file to write")
    p.add_argument("--set", action="append", metavar="PATH=VALUE", help="override a parameter before writing")
    p.add_argument("--overwrite", action="store_true", help="replace FILE.toml when it exists")
    p.set_defaults(func=cmd_params)
    p = sub.add_parser("report", help="rebuild figures and report from the files in DIR")
    p.add_argument("dir")
    p.set_defaults(func=cmd_report)
    return ap


def enable_compilation_cache() -> str | None:
    """JAX's persistent compilation cache for the command line, unless the user chose otherwise.

    Compiling is most of a short run's time (about 5-10 s per program on 2 cores, one program
    per architecture in ``compare``); with the cache a repeated ``compare`` reads the executables back (benchmarks/).
    ``JAX_COMPILATION_CACHE_DIR`` set: JAX uses it as it is. ``EFFCOMPARE_CACHE=0``: no cache.
    Otherwise ``$XDG_CACHE_HOME/effcompare/jax`` (default ``~/.cache/effcompare/jax``).
    Returns the folder in use, or None.
    """
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    if os.environ.get("EFFCOMPARE_CACHE", "1").strip() in ("0", "false", "no", "off"):
        return None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    folder = os.path.join(base, "effcompare", "jax")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:  # a read-only home: run without the cache
        return None
    import jax

    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return folder


def main(argv=None) -> int:
    """The command line (``argv`` None: ``sys.argv``, and Ctrl-C/SIGTERM end the run within a
    second with exit 130/143, its unfinished output removed: effcompare/interrupt.py)."""
    if argv is None:
        from .interrupt import install

        install()
    ap = build_parser()
    args = ap.parse_args(argv)
    if args.command != "list":
        enable_compilation_cache()
    try:
        return int(args.func(args) or 0)
    except InputError as exc:
        print(f"effcompare: error: {short(str(exc), 2000)}", file=sys.stderr)
        return 2
    except RunError as exc:
        print(f"effcompare: run failed: {short(str(exc), 2000)}", file=sys.stderr)
        return 1
    except OSError as exc:  # a fault of the file system: the path and what went wrong, no traceback
        where = f"{short(exc.filename)}: " if exc.filename else ""
        print(f"effcompare: run failed: {where}{short(exc.strerror or str(exc))}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("effcompare: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
