"""Where a sweep's time goes: XLA's CPU kernels, one by one, attributed to effcompare's source lines.

    python benchmarks/profile_sweep.py [--n 1024] [--fraction 0.2] [--devices 1] [--top 30]

Runs the benchmark's sweep (``bench_sweep.py``: dc_pump on static_loading, the N-variant grid)
once to compile and warm up, then once under ``jax.profiler.trace``, reads the trace back with
``jax.profiler.ProfileData`` and sums the time of every XLA CPU kernel (a "thunk": one fused loop,
a while loop's bookkeeping, a custom call) over the run. Each kernel is named in the compiled HLO,
whose metadata holds the JAX operation and a stack of source frames; the report divides the
kernel time by the attempts of the busiest variant and by N (ns per variant and attempt) and
sums it three ways: by kernel, by the JAX operation's last name (``stage``: inside RODAS4's
stage loop), and by the effcompare functions on the kernel's stack (inclusive).

The figures are thread time: XLA runs independent kernels on its two threads at once, so they
add up to more than the wall time (the ratio is printed). The trace itself slows the run by
~10-30 %. ``--devices 1`` (default): one device, the whole batch in one loop, which is where the
kernels of one loop are seen; effcompare's default splits a batch over one device per core.
It is how the linear algebra's transposes and reductions, the cycle table's binary searches,
the Jacobian's tangents fused into a gather and the per-solve residual checks were found
(docs/solver.md says what replaced them). Nothing is asserted.
"""

from __future__ import annotations

import argparse
import collections
import glob
import os
import re
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))


def _hlo_tables(hlo: str):
    """(kernel name -> (shape, op_name, stack frame id), frame id -> [(file, function, line), ...])."""
    meta = {}
    for m in re.finditer(r"%([\w.\-]+) = (\S+) [^\n]*?op_name=\"([^\"]+)\"(?:[^\n]*?stack_frame_id=(\d+))?", hlo):
        meta[m.group(1)] = (m.group(2), m.group(3), int(m.group(4) or 0))

    def section(name):
        if "\n" + name + "\n" not in hlo:
            return []
        return hlo.split("\n" + name + "\n", 1)[1].split("\n\n", 1)[0].splitlines()

    files = {int(a): b.strip('"').split("/")[-1] for a, b in (ln.split(" ", 1) for ln in section("FileNames"))}
    funcs = {int(a): b.strip('"') for a, b in (ln.split(" ", 1) for ln in section("FunctionNames"))}
    locs, frames = {}, {}
    for ln in section("FileLocations"):
        m = re.match(r"(\d+) \{file_name_id=(\d+) function_name_id=(\d+) line=(\d+)", ln)
        if m:
            locs[int(m.group(1))] = (files.get(int(m.group(2)), "?"), funcs.get(int(m.group(3)), "?"), int(m.group(4)))
    for ln in section("StackFrames"):
        m = re.match(r"(\d+) \{file_location_id=(\d+)(?: parent_frame_id=(\d+))?", ln)
        if m:
            frames[int(m.group(1))] = (int(m.group(2)), int(m.group(3) or 0))

    def chain(fid):
        out, seen = [], set()
        while fid and fid in frames and fid not in seen:
            seen.add(fid)
            loc, parent = frames[fid]
            if loc in locs:
                out.append(locs[loc])
            fid = parent
        return out

    return meta, chain


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1024, help="variants (a square number)")
    ap.add_argument("--fraction", type=float, default=0.2, help="share of static_loading to run (default 0.2)")
    ap.add_argument("--devices", type=int, default=1, help="CPU devices to split the batch over (default 1)")
    ap.add_argument("--top", type=int, default=30)
    args = ap.parse_args(argv)
    os.environ["EFFCOMPARE_DEVICES"] = str(args.devices)

    import bench_sweep as bench
    import jax
    import numpy as np

    from effcompare.architectures.registry import resolve_architecture
    from effcompare.mechanics import MODELS
    from effcompare.params import broadcast_batch
    from effcompare.solver import CycleArrays, SolverOptions, _compiled, batch_devices, pad_batch

    arch, ps = resolve_architecture(bench.ARCH)
    cyc = bench.make_cycle(args.fraction)
    mech = MODELS[cyc.mechanics]
    pump, charge = bench.variant_grid(args.n)
    batch, n = broadcast_batch(ps.tree(), {"pump.displacement": bench.cm3rev_to_si(pump),
                                           "charge_pump.displacement": bench.cm3rev_to_si(charge)})
    devices = batch_devices(n)
    opts = SolverOptions(record=False).for_batch(-(-n // devices))
    n_out, per, _ = opts.grid(cyc.duration)
    batch = pad_batch(batch, devices)
    ca = CycleArrays.from_cycle(cyc)
    compiled = _compiled(arch, mech, opts, n_out, per, True, devices=devices).lower(batch, ca).compile()
    out = jax.block_until_ready(compiled(batch, ca))
    attempts = int(np.max(np.asarray(out["solver"]["steps"]) + np.asarray(out["solver"]["rejected"])))
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(batch, ca))
            wall = time.perf_counter() - t0
        trace = glob.glob(d + "/**/*.xplane.pb", recursive=True)[0]
        data = jax.profiler.ProfileData.from_file(trace)
        kernels, calls = collections.Counter(), collections.Counter()
        skip = ("ThunkExecutor", "Transpose", "TransposePlan", "SlinkyThreadPool")
        for plane in data.planes:
            for line in plane.lines:
                if "XLAEigen" not in line.name:  # XLA's CPU worker threads
                    continue
                for ev in line.events:
                    if not ev.name.startswith(skip):
                        kernels[ev.name] += ev.duration_ns
                        calls[ev.name] += 1
    meta, chain = _hlo_tables(compiled.as_text())
    per = attempts * n  # ns per variant and attempt
    total = sum(kernels.values())
    print(
        f"dc_pump {cyc.name}, N = {n} on {devices} device(s): run {wall:.3f} s under the trace, busiest variant "
        f"{attempts} attempts -> {1e9 * wall / per:.0f} ns wall per variant and attempt; kernels {total / per:.0f} ns "
        f"thread time ({total / 1e9 / wall:.2f}x the wall: XLA's two threads), {sum(calls.values()) / attempts:.0f} "
        "kernel calls per attempt"
    )
    print("\n-- by kernel (ns per variant and attempt, calls per attempt, output shape, JAX operation) --")
    for k, v in kernels.most_common(args.top):
        shape, op, _ = meta.get(k, ("?", "?", 0))
        print(f"{v / per:7.0f}  {calls[k] / attempts:6.1f}  {k[:36]:36s} {shape[:24]:24s} {op[-60:]}")
    by_op, by_func = collections.Counter(), collections.Counter()
    for k, v in kernels.items():
        shape, op, frame = meta.get(k, ("?", k, 0))
        where = "stage" if "/while/body/while/body/" in op else "step"
        by_op[(where, op.split("/")[-1])] += v
        for key in {f"{f}:{fn}" for f, fn, _ in chain(frame)} or {"(no source frame)"}:
            by_func[key] += v
    print("\n-- by JAX operation (stage: in RODAS4's stage loop) --")
    for (where, op), v in by_op.most_common(args.top):
        print(f"{v / per:7.0f}  {where:5s} {op}")
    print("\n-- by effcompare function on the kernel's stack (inclusive) --")
    for k, v in by_func.most_common(args.top):
        print(f"{v / per:7.0f}  {k}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
