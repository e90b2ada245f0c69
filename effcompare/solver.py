"""Programs and batching: the simulation compiled once per static arguments and run over batches.

``_compiled`` jits ``integrator.simulate`` (vmapped over a batch of variants, split over CPU
devices with ``jax.shard_map``, or vmapped over cycles) once per architecture, mechanics, solver
options and static shapes (``program_grid``, ``lookup.program_rows``), ``Program`` reuses it from
the program store across processes (effcompare/programs.py), and ``run`` and ``run_cycles`` are
the entry points: parameters and cycles in, arrays of integrals, extrema and time series out.

The layers below: effcompare/options.py (solver settings), lookup.py (the cycle as arrays),
rosenbrock.py (the schemes), integrator.py (the model and the adaptive loop), linalg.py and
sparsity.py (the linear algebra and the Jacobian's colouring). Their names are re-exported here.
"""

from __future__ import annotations

import collections
import functools
import os
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any, TypeVar

import jax
import numpy as np

from . import programs
from .integrator import (  # noqa: F401  (re-exported: the solver's names in one place)
    ENERGY_RATE_SCALE,
    ENGINE_STATE_SCALE,
    FUEL_RATE_SCALE,
    _energy_error,
    _extrema,
    _system,
    model_initial_state,
    model_state_scale,
    simulate,
)
from .lookup import (  # noqa: F401
    PROGRAM_ROWS_MIN,
    ROW_LOOKUP_CORRECTIONS,
    ROW_LOOKUP_MAX_BINS,
    TABLE_RATE_WINDOW,
    CycleArrays,
    _bucket,
    command_rate,
    inputs_at,
    program_rows,
    row_index,
    row_lookup,
    table_rate,
)
from .options import LANES_MIN_BATCH, SolverOptions  # noqa: F401
from .params import tracing
from .rosenbrock import GAMMA, RODAS4_A, RODAS4_C, RODAS4_GAMMA, rodas3_step, rodas4_step  # noqa: F401

if TYPE_CHECKING:
    from .architectures import Architecture
    from .cycles import Cycle
    from .mechanics import Mechanics
    from .paramtree import ParamTree

T = TypeVar("T")  # a pytree of variants (a ParamTree of stacked leaves), returned as it came

# XLA CPU compile options for every simulation program. The MLIR fusion emitters (XLA's CPU default
# in this jaxlib) take about twice as long to compile these programs as the classic elemental
# emitters, for the same run time and results equal to 1e-15 (dc_pump static_loading, one variant:
# compile 8.6-16.1 s -> 4.7-8.1 s in three alternating pairs; N = 256 vectorised: 17-19 s -> 14.5 s,
# run time within the noise). Compiling is most of a comparison's time. EFFCOMPARE_XLA_DEFAULTS=1
# keeps XLA's defaults.
COMPILER_OPTIONS = {} if os.environ.get("EFFCOMPARE_XLA_DEFAULTS", "").strip() in ("1", "true") else {
    "xla_cpu_use_fusion_emitters": False,
}


def _traced(arch, mech, options, n_out, per, p, cyc, tol=None):
    """``simulate`` as ``_compiled`` traces it: a numeric parameter that the architecture reads
    from its parameter set rather than from ``p`` raises (params.tracing), unless its build read
    it (then it is part of the architecture's key). ``tol``: the traced tolerances (``simulate``)."""
    with tracing():
        return simulate(arch, mech, options, n_out, per, p, cyc, tol)

# The static shapes ``run`` and ``run_cycles`` give a program, rounded up to powers of two with these
# floors, so that cycles of one mechanics model share compiled programs (in a process and in the
# persistent compilation cache): cycles up to 512 rows and 20.48 s (static_loading, lane_change_20kmh,
# short hand-made ones) run on one program per architecture, mechanics and solver setting. The cost
# of the padding: a sample past the cycle's end is one evaluation of the model and no step (a 2 s
# cycle has 1,848 of them), a padded row none.
PROGRAM_SAMPLES_MIN = 2048


def program_grid(options: SolverOptions, duration: float) -> tuple[int, int]:
    """(n_out, per): the static sample and step counts of the program for a cycle of ``duration``.

    Adaptive: the program takes the cycle's own samples from its traced duration (as for a batch
    of cycles), so the sample count is only an upper bound: without time series (1, 1); with
    them the cycle's count rounded up (``PROGRAM_SAMPLES_MIN``), the series cut back to the
    cycle's own samples afterwards (``trim_series``). Fixed step: the count sets the step, (n_out,
    per) as ``options.grid`` gives them."""
    n_out, per, _ = options.grid(duration)
    if options.method != "adaptive":
        return n_out, per
    if not options.record:
        return 1, 1
    return _bucket(n_out, PROGRAM_SAMPLES_MIN), 1


def trim_series(series: dict, options: SolverOptions, duration: float, axis: int = 0) -> dict:
    """An adaptive run's time series (``axis``: the samples) cut to the cycle's own samples and its
    end state, from a program that holds more (``program_grid``)."""
    n_own = options.grid(duration)[0]
    if options.method != "adaptive" or next(iter(series.values())).shape[axis] == n_own + 1:
        return series
    take = np.r_[0:n_own, -1]
    return {k: np.take(v, take, axis=axis) for k, v in series.items()}


def _compiled(arch, mech, options, n_out, per, batched, over_cycles=False, devices=1):
    """The simulation for these static arguments as a function of (params, cycle arrays): the
    program of ``_program`` for the options' static part (``SolverOptions.program_options``)
    with their tolerances and step limits bound as its traced argument, so that runs differing
    only in those share one compiled program (``Bound``). The program is looked up on every call
    (not kept beside the bound values), so that ``_program``'s cache sees every use of it: a
    program still in use is never dropped from it and made again under another object."""
    program = _program(arch, mech, options.program_options(), n_out, per, batched, over_cycles, devices)
    return _bound(program, tuple(options.traced_values().tolist()))  # a fixed step's: unused (static)


@functools.lru_cache(maxsize=64)
def _bound(program, tol: tuple[float, ...]):
    return Bound(program, np.asarray(tol, dtype=np.float64))


@functools.lru_cache(maxsize=16)  # each compiled program maps ~1,000 memory regions (vm.max_map_count)
def _program(arch, mech, options, n_out, per, batched, over_cycles=False, devices=1):
    """The jitted simulation, one per distinct set of static arguments: architectures and
    mechanics compare by structure (architectures/base.py), so every case, chunk and override
    of one design shares it (and ``executable``'s compiled programs). Its function takes
    (params, cycle arrays, tolerances): ``_compiled`` binds the last (unused by a fixed step).

    ``batched``: vmapped over the variants (params' leading axis); with ``devices`` > 1 the
    variants are split over that many devices (``jax.shard_map``): each device runs the vmapped
    program on its share, its own adaptive loop, at the same time as the others (no
    communication: a device's loop ends when its own variants are done). The batch must be a
    multiple of ``devices`` (``call_batched`` pads it)."""
    fn = functools.partial(_traced, arch, mech, options, n_out, per)
    if options.method != "adaptive":  # the fixed step: static, its tolerance argument unused
        fn = functools.partial(_drop_tol, fn)
    if batched:
        fn = jax.vmap(fn, in_axes=(0, None, None))
        if devices > 1:
            from jax.sharding import Mesh, PartitionSpec

            mesh = Mesh(np.array(jax.devices()[:devices]), ("variants",))
            # check_vma=False: the loop's carries start as constants and become per-variant
            # values, which the replication checker would have to be told about one by one
            fn = jax.shard_map(
                fn,
                mesh=mesh,
                in_specs=(PartitionSpec("variants"), PartitionSpec(), PartitionSpec()),
                out_specs=PartitionSpec("variants"),
                check_vma=False,
            )
    if over_cycles:
        fn = jax.vmap(fn, in_axes=(None, 0, None))
    what = (arch, mech, options, n_out, per, batched, over_cycles, devices)
    return Program(fn, ", ".join(programs.describe(w) for w in what), devices if batched else 1)


def clear_programs() -> None:
    """Forget every program and executable of this process (the next run traces and compiles
    again, e.g. after a module constant that programs bake in has been changed)."""
    _bound.cache_clear()
    _program.cache_clear()
    with _EXECUTABLES_LOCK:
        _EXECUTABLES.clear()


def _drop_tol(fn, p, cyc, tol):
    return fn(p, cyc)


class Bound:
    """A ``Program`` of (params, cycle arrays, tolerances) with the tolerances bound: called,
    lowered and compiled as a function of (params, cycle arrays), as ``executable`` and
    ``call_batched`` take it. Runs that differ only in the bound values share the program's
    compiled executable."""

    def __init__(self, program: Program, tol: np.ndarray):
        self.program = program
        self.tol = np.asarray(tol, dtype=np.float64)
        self._key = (id(program), tuple(self.tol.tolist()))

    def __hash__(self) -> int:
        return hash(self._key)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Bound) and other.program is self.program and other._key == self._key

    @property
    def description(self) -> str:
        return self.program.description

    @property
    def devices(self) -> int:
        return self.program.devices

    def __call__(self, *args: Any) -> Any:
        return executable(self, *args)(*args)

    def lower(self, *args: Any) -> jax.stages.Lowered:
        """The program lowered for ``args`` and the bound tolerances."""
        return self.program.lower(*args, self.tol)

    def compile(self, *args: Any) -> Callable[..., Any]:
        """A callable of ``args`` running the program's executable (``executable``'s, one per
        program and shapes whatever the bound values) with the bound tolerances."""
        ex = executable(self.program, *args, self.tol)
        tol = self.tol

        def call(*a: Any) -> Any:
            return ex(*a, tol)

        return call


class Program:
    """A simulation program: the function ``fn`` of (params, cycle arrays), its ``jitted`` form,
    the text of the static arguments that determine it (``description``: with the arguments'
    shapes it names the program in the store, effcompare/programs.py) and the devices a batch is
    split over. ``executable`` compiles it (from the store where it is enabled)."""

    def __init__(self, fn, description: str, devices: int = 1):
        self.fn = fn
        self.jitted = jit(fn)
        self.description = description
        self.devices = devices

    def __call__(self, *args):
        return executable(self, *args)(*args)

    def lower(self, *args: Any) -> jax.stages.Lowered:
        """``jax.jit(fn).lower``: the program traced in this process."""
        return self.jitted.lower(*args)

    def compile(self, *args: Any) -> Callable[..., Any]:
        """A callable of ``args``'s structure running the compiled program: the stored export
        where the store has it, else exported now (and stored), else (the store off, or the
        export failed: logged) ``jitted`` compiled directly."""
        leaves, tree = jax.tree_util.tree_flatten(args)
        leaves = [np.asarray(x) for x in leaves]
        if programs.store() is None:
            programs.log(None, "traced", "the program store is off")
            return self.lower(*args).compile()
        shapes = tuple((x.shape, str(x.dtype)) for x in leaves)
        name = programs.program_name(self.description, str(tree), shapes, COMPILER_OPTIONS)
        if name is None:
            programs.log(None, "traced", "the program's description holds an object address")
            return self.lower(*args).compile()
        exported, how, reason = programs.load(name), "loaded", ""
        if exported is None:
            how = "exported"
            try:
                flat = jax.jit(lambda *xs: self.fn(*jax.tree_util.tree_unflatten(tree, xs)))
                exported = jax.export.export(flat)(*(jax.ShapeDtypeStruct(x.shape, x.dtype) for x in leaves))
            except Exception as exc:  # e.g. a custom call without a stability guarantee
                programs.log(name, "traced", f"export failed: {type(exc).__name__}: {str(exc)[:300]}")
                return self.lower(*args).compile()
            reason = programs.save(name, exported)
        kw = {}
        if self.devices > 1:  # the exported call runs in a context of the devices it was exported for
            from jax.sharding import Mesh, NamedSharding, PartitionSpec

            mesh = Mesh(np.array(jax.devices()[: self.devices]), ("variants",))
            n_params = len(jax.tree_util.tree_leaves(args[0]))
            split, whole = NamedSharding(mesh, PartitionSpec("variants")), NamedSharding(mesh, PartitionSpec())
            kw = {"in_shardings": tuple([split] * n_params + [whole] * (len(leaves) - n_params)),
                  "out_shardings": split}
        compiled = jit(exported.call, **kw).lower(*leaves).compile()
        programs.log(name, how, reason)

        def call(*a):
            return compiled(*(np.asarray(x) for x in jax.tree_util.tree_leaves(a)))

        return call


def batch_devices(n: int) -> int:
    """Devices a batch of ``n`` variants is split over: every device of JAX's default backend (on
    the CPU one per core, ``effcompare.set_cpu_devices``; ``EFFCOMPARE_DEVICES`` sets the count),
    at most ``n``; 1 when host threads (``EFFCOMPARE_THREADS`` > 1) split the batch instead."""
    if host_threads() > 1:
        return 1
    return max(1, min(len(jax.devices()), n))


def jit(fn: Callable[..., Any], **kw: Any) -> jax.stages.Wrapped:
    """``jax.jit`` with effcompare's compile options (``COMPILER_OPTIONS``)."""
    return jax.jit(fn, compiler_options=dict(COMPILER_OPTIONS) or None, **kw)


_EXECUTABLES: collections.OrderedDict = collections.OrderedDict()
_EXECUTABLES_LOCK = threading.Lock()
_EXECUTABLES_KEEP = 8


def host_threads() -> int:
    """Host threads that run parts of a batch side by side: ``EFFCOMPARE_THREADS``, default 1.

    EXPERIMENTAL above 1. XLA's CPU runtime runs a compiled call on the calling thread and
    releases the GIL, so two parts on two threads ran 1.8x faster on 2 cores (N = 256,
    benchmarks/README.md); but the same runs deadlocked now and then (a 256-variant sweep stopped
    at 0 % CPU in 2 of about 8 tries, and every try under XLA's single-thread flags), so one
    thread is the default and the flags force it. By default a batch is split over the CPU
    devices instead (``batch_devices``), which host threads above 1 turn off.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if "intra_op_parallelism_threads=1" in flags or "xla_cpu_multi_thread_eigen=false" in flags:
        return 1
    env = os.environ.get("EFFCOMPARE_THREADS", "").strip()
    if not env:
        return 1
    try:
        return max(1, int(env))
    except ValueError:
        raise ValueError(f"EFFCOMPARE_THREADS={env!r} is not a whole number of threads") from None


def executable(jitted: Program | Bound | jax.stages.Wrapped, *args: Any) -> Callable[..., Any]:
    """The compiled executable of ``jitted`` for these argument shapes (compiled once, then reused).

    Ahead-of-time, so that the compile is done once before threads call it (and can be timed
    apart: ``benchmarks/``).
    """
    if isinstance(jitted, Bound):  # the program's own entry: bound values take no room of their own
        return jitted.compile(*args)
    leaves, tree = jax.tree_util.tree_flatten(args)
    key = (jitted, tree, tuple((np.shape(x), str(getattr(x, "dtype", None) or np.result_type(x))) for x in leaves))
    with _EXECUTABLES_LOCK:
        ex = _EXECUTABLES.get(key)
        if ex is None:
            ex = _EXECUTABLES[key] = (jitted.compile(*args) if isinstance(jitted, Program)
                                      else jitted.lower(*args).compile())
            while len(_EXECUTABLES) > _EXECUTABLES_KEEP:  # the oldest go: their code is unmapped
                _EXECUTABLES.popitem(last=False)
        _EXECUTABLES.move_to_end(key)
    return ex


def split_batch(params: T, threads: int) -> tuple[list[T], int]:
    """(parts, n): the leading (variant) axis cut into ``threads`` equal parts, the last padded
    by repeating the last variant so that every part has the same shape (one compile)."""
    n = int(np.shape(jax.tree_util.tree_leaves(params)[0])[0])
    t = max(1, min(threads, n))
    m = -(-n // t)
    padded = pad_batch(params, t)  # t * m variants
    return [jax.tree_util.tree_map(lambda a, i=i: np.asarray(a)[i * m : (i + 1) * m], padded) for i in range(t)], n


# A batch runs in sequential calls of at most this many variants per device (``chunk_batch``).
# Measured on dc_pump static_loading on 2 devices of a 2-vCPU VM: 1.8-2.1 ms per variant with 128
# and 242 variants per device, 3.1-3.5 ms with 512 (the largest arrays of a kernel, the Jacobian's
# tangents and the LU, reach ~0.5 MB there: more than the core's cache holds); on another VM one
# call of 512 per device cost the same as 128, so the best size depends on the machine's cache.
MAX_LANES_PER_DEVICE = 256


def lanes_per_device(n: int, devices: int = 1) -> int:
    """The variants per device of each call ``chunk_batch`` makes of n variants (what
    ``SolverOptions.for_batch`` chooses the linear solver by): n over the fewest calls of at most
    ``MAX_LANES_PER_DEVICE`` per device, rounded up."""
    calls = max(1, -(-n // (MAX_LANES_PER_DEVICE * devices)))
    per_call = -(-n // calls)  # ceiling divisions
    return -(-per_call // devices)


def chunk_batch(params: T, devices: int = 1) -> tuple[list[T], int]:
    """(chunks, n): the variants of ``params`` in k equal chunks of at most
    ``MAX_LANES_PER_DEVICE`` x ``devices`` variants, each a multiple of ``devices`` (the last padded
    by repeating the last variant: one shape, one compile). One chunk when the batch fits."""
    n = int(np.shape(jax.tree_util.tree_leaves(params)[0])[0])
    m = lanes_per_device(n, devices) * devices  # variants per call
    k = -(-n // m)
    idx = np.minimum(np.arange(k * m), n - 1)
    padded = jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], params) if k * m != n else params
    return [jax.tree_util.tree_map(lambda a, i=i: np.asarray(a)[i * m : (i + 1) * m], padded) for i in range(k)], n


def call_batched(
    jitted: Program | Bound | jax.stages.Wrapped,
    params: ParamTree,
    cyc: CycleArrays,
    threads: int | None = None,
    compiled: Callable[..., Any] | None = None,
    devices: int = 1,
) -> dict[str, Any]:
    """Run a vmapped, jitted simulation over the variants of ``params`` on ``threads`` host threads.

    With one thread (the default, see ``host_threads``) the batch runs in sequential calls of one
    compiled program (``chunk_batch``: at most ``MAX_LANES_PER_DEVICE`` variants per device; one
    call for most batches). ``devices``: the device count ``jitted`` splits a call over
    (``_compiled``); each call is padded to a multiple of it by repeating its last variant. Returns
    numpy arrays, variants in order. ``compiled``: an executable of ``jitted`` for one call
    (``benchmarks/`` times its compile apart).
    """
    threads = host_threads() if threads is None else threads
    if threads <= 1:
        parts, n = chunk_batch(params, devices)
        ex = compiled if compiled is not None else executable(jitted, parts[0], cyc)
        outs = [jax.tree_util.tree_map(np.asarray, ex(q, cyc)) for q in parts]
        return jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:n], *outs)
    parts, n = split_batch(params, threads)
    if devices > 1:
        parts = [pad_batch(q, devices) for q in parts]
    ex = compiled if compiled is not None else executable(jitted, parts[0], cyc)
    with ThreadPoolExecutor(len(parts)) as pool:
        outs = list(pool.map(lambda q: jax.block_until_ready(ex(q, cyc)), parts))
    m = -(-n // len(parts))  # variants per part before the padding to the devices
    outs = [jax.tree_util.tree_map(lambda a: np.asarray(a)[:m], o) for o in outs]
    return jax.tree_util.tree_map(lambda *a: np.concatenate(a)[:n], *outs)


def pad_batch(params: T, multiple: int) -> T:
    """``params`` (leading axis: the variants) padded to a multiple of ``multiple`` variants by
    repeating the last one."""
    n = int(np.shape(jax.tree_util.tree_leaves(params)[0])[0])
    m = -(-n // multiple) * multiple
    if m == n:
        return params
    idx = np.minimum(np.arange(m), n - 1)
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[idx], params)


def run(
    arch: Architecture,
    mech: Mechanics,
    params: ParamTree,
    cycle: Cycle | CycleArrays,
    options: SolverOptions = SolverOptions(),
    *,
    batched: bool = False,
    threads: int | None = None,
) -> dict[str, Any]:
    """Run one variant (``batched=False``) or a batch whose params leaves lead with the variant axis.

    ``cycle``: a Cycle, or CycleArrays already built (cycles padded to one shape share a program).

    A batch is split over ``batch_devices`` devices (on the CPU, one per core), in calls of at most
    ``MAX_LANES_PER_DEVICE`` variants per device (``chunk_batch``), or runs on ``threads`` host
    threads (default: ``host_threads()``, one). Returns numpy arrays (a nested dict).
    """
    cyc = cycle if isinstance(cycle, CycleArrays) else CycleArrays.for_program(cycle)
    n_out, per = program_grid(options, float(cycle.duration))
    n = int(np.shape(jax.tree_util.tree_leaves(params)[0])[0]) if batched else 1
    t = max(1, host_threads() if threads is None else threads)
    d = batch_devices(-(-n // t)) if batched and t == 1 else 1
    lanes = lanes_per_device(n, d) if t == 1 else -(-n // t)
    fn = _compiled(arch, mech, options.for_batch(lanes), n_out, per, batched, devices=d)
    if batched:
        out = call_batched(fn, params, cyc, threads, devices=d)
    else:
        out = jax.tree_util.tree_map(np.asarray, executable(fn, params, cyc)(params, cyc))
    if "series" in out:
        out["series"] = trim_series(out["series"], options, float(cycle.duration), axis=1 if batched else 0)
    return out


def run_cycles(
    arch: Architecture,
    mech: Mechanics,
    params: ParamTree,
    cycles: Sequence[Cycle],
    options: SolverOptions = SolverOptions(),
) -> list[dict[str, Any]]:
    """Run one variant on several cycles in one vmapped call.

    One compilation serves them all: the cycles are padded to the same row count. ``mech`` is
    their mechanics, or a ``Union`` (mechanics/union.py) when they differ: each cycle then runs
    on its own model (``cycle.mechanics``) inside the one program, and its final state comes
    back in that model's layout. Adaptive: every cycle keeps its own output samples (its
    ``duration`` / ceil(duration / ``output_interval``)) and steps, as when run alone. Fixed:
    they share the step count of the longest, each stepping at its duration / steps (so the
    shorter ones at a smaller step than ``options.dt``, never a larger one), sampled at the same
    count of points. Returns a list of results, one per cycle, as ``run`` does.
    """
    from .mechanics import MODELS, Union

    longest = max(c.duration for c in cycles)
    n_out, per = program_grid(options, longest)
    union = isinstance(mech, Union)
    sel = [mech.index(c.mechanics) if isinstance(mech, Union) else 0 for c in cycles]
    stacked = CycleArrays.stack(cycles, sel, rows=program_rows(max(c.time.size for c in cycles)))
    fn = _compiled(arch, mech, options.for_batch(len(cycles)), n_out, per, False, True)
    out = jax.tree_util.tree_map(np.asarray, executable(fn, params, stacked)(params, stacked))
    results = []
    for i, c in enumerate(cycles):
        r = jax.tree_util.tree_map(lambda a, i=i: a[i], out)
        if union:
            na = r["final_state"].shape[0] - len(mech.state_names)
            own = MODELS[c.mechanics].state_names
            r["final_state"] = np.concatenate(
                [r["final_state"][:na], r["final_state"][na:][[mech.state_names.index(s) for s in own]]]
            )
            if "series" in r and c.mechanics != "switching":  # the signal only the switching model has
                r["series"].pop("travel_weight", None)
        if "series" in r:  # this cycle's samples, then its end
            r["series"] = trim_series(r["series"], options, c.duration)
        results.append(r)
    return results
