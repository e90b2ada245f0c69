"""Bounds on the work a run takes on, checked before the first simulation.

- **Cycle length.** A cycle (a cycle file or an imported log) lasts at most
  ``MAX_DURATION_S`` (12 h: a whole working shift with margin) and has at most ``MAX_ROWS`` rows
  (2^22: an 8-hour log at 100 Hz is 2.88 million); a longer one is refused as bad input with how
  to shorten it (split it, or a coarser ``resample_interval`` / ``start``/``end`` for a log).
  It lasts at least ``MIN_DURATION_S``.
- **Recorded time series.** A recorded run keeps at most ``MAX_RECORDED_SAMPLES`` samples per
  case: a cycle longer than that many output intervals is recorded at a coarser interval
  (``recording_options``: the smallest of 1, 2, 5 x 10^k s that fits), stated in the manifest's
  ``solver.output_interval_s`` and ``solver.output_interval_note``. The integration itself is
  unchanged: the adaptive steps are chosen by the error control (at most ``max_step``), the
  energies are integrated at every step; only the samples of the series are fewer.
- **Memory.** ``estimate_bytes`` is the peak resident memory a comparison is expected to reach:
  a fixed base (the interpreter, JAX and the compiled programs) plus, per case, the cycle's
  arrays and its recorded series; the coefficients are measured (``BASE_BYTES``,
  ``BYTES_PER_SERIES_VALUE``, ``BYTES_PER_CYCLE_ROW``). ``check_memory`` refuses a run whose
  estimate exceeds the memory available (``available_bytes``: /proc/meminfo's MemAvailable,
  or what a cgroup limit leaves, whichever is less) with one sentence giving both and how to
  shorten the run. ``estimate_sweep_bytes`` is the same for a sweep (``size``): a base and a
  batch of ``--chunk`` variants per process that runs chunks, plus the result rows of every
  variant on every cycle, which the sweep holds until it writes them.
- **CPU time.** ``estimate_cpu_seconds`` is the CPU time a recorded run (``simulate``,
  ``compare``) is expected to take, from its cycles alone (numpy, no JAX): per case, the
  simulated seconds and the cycle's rows times the architecture's measured rates on a smooth
  input (``CPU_S_PER_SIMULATED_S``, ``CPU_S_PER_ROW``), plus ``CPU_S_PER_REVERSAL`` for every
  *reversal* of an input (:func:`input_reversals`: a row where the articulation command, the
  engine speed or the travel speed turns back after a change of more than ``REVERSAL_STEPS``
  each way, the zigzag of sensor noise; a recorded motion turns smoothly, through changes below
  it). Sensor noise makes every such row a corner that the adaptive steps resolve: the first
  120 s of the 100 Hz shift log turn back at 11,476 of their 12,001 rows and take dc_pump 3 times
  the CPU time of the same log low-passed at 2 Hz. ``check_cpu_time``
  refuses a run over ``max_cpu_hours`` (default ``MAX_CPU_HOURS``) in one sentence with the
  estimate, the bound and how to shorten the run (a log's ``filter_hz``, ``start``/``end``, or
  ``--max-cpu-hours``).
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np

from .errors import InputError

if TYPE_CHECKING:
    from .options import SolverOptions

MAX_DURATION_S = 12 * 3600.0
MIN_DURATION_S = 1e-3
MAX_ROWS = 1 << 22
MAX_RECORDED_SAMPLES = 1 << 18  # 43.7 min at the default 10 ms; an 8-hour cycle is recorded every 200 ms
STEPS_PER_SECOND = 400_000  # adaptive: attempts per simulated second before a run counts as stalled
# (max_steps_per_sample, 4000, at the default 10 ms interval; scaled with a coarser interval)

# measured on dc_pump (one_dof, 46 recorded signals) with /usr/bin/time -v: peak RSS of
# `simulate` on 300 s and 1200 s cycles at 10 ms (30,000 and 120,000 samples, 3,001 and 12,001 rows)
# (576 MB and 704 MB: 530 MB of base and ~30 bytes per recorded value; the coefficients below are
# about twice that, so that the check refuses only what would not fit)
BASE_BYTES = 900 * 2**20
BYTES_PER_SERIES_VALUE = 60  # a recorded sample of one signal: XLA's buffer, the host copies, the frame, the CSV text
BYTES_PER_CYCLE_ROW = 6 * 8 * 12  # six columns of float64: the file's values, the padded program arrays, copies
# reading a cycle file or log (effcompare/tables.py), peak RSS over the file's size, measured with
# /usr/bin/time -v on the 8-hour 100 Hz shift log of 88.5 MB (scripts/make_shift_log.py): 0.94 GB
# (11x) on pandas' path, 2.4 GB (27x) when its data rows hold quotes (the csv module's path)
IMPORT_BYTES_PER_FILE_BYTE = 32
# a sweep (size), measured with /usr/bin/time -v: dc_pump on static_loading, 512 variants, one
# process: 487 MB peak RSS at --chunk 64, 528 MB at --chunk 512 (~92 kB per variant of a batch);
# a result row of one variant on one cycle: ~2.8 kB as a dict, ~0.8 kB in the frame, ~0.5 kB of
# CSV text (tracemalloc). The coefficients are about twice that.
BYTES_PER_BATCH_VARIANT = 192 * 1024
BYTES_PER_SWEEP_ROW = 8 * 1024
SERIES_SIGNALS = 60  # an upper bound on the signals one case records (the widest architecture on 3-DOF)


# CPU time of a recorded run, measured with /usr/bin/time -v on the synthetic 8-hour 100 Hz shift log
# (scripts/make_shift_log.py; docs/bounded-work.md has the figures) recorded every 0.2 s, one
# process: user + system CPU seconds, the import and the compile included. The smooth input is the
# log low-passed at 2 Hz (filter_hz = 2.0). dc_pump: 47.6 CPU-s on its first 120 s, 1085 on its
# first 1800 s (0.62 CPU-s per simulated second beyond the first 120 s: the later cycles cost more
# than the first). electric: 51.3 CPU-s on the first 120 s. valve_hydrostatic lands its steps on
# every row, so its time goes with the rows: on the first 120 s, 142 CPU-s on the 12,001 rows at
# 10 ms, 70.0 on the 2,401 at 50 ms (0.0075 CPU-s per row and 52 CPU-s besides). dc_pump and
# electric cross the rows under error control: their time goes with the simulated time. electric's
# and valve_hydrostatic's per-second rates are their 120 s rates times dc_pump's 0.62 / 0.40 (the
# 1800 s rate over the 120 s one). The coefficients are twice those rates (a loaded machine, other
# cycles); an architecture not listed takes the largest of each.
CPU_S_PER_SIMULATED_S = {"dc_pump": 2 * 0.62, "electric": 2 * 0.67, "valve_hydrostatic": 2 * 0.67}
CPU_S_PER_ROW = {"dc_pump": 0.0, "electric": 0.0, "valve_hydrostatic": 2 * 0.0075}
# dc_pump on the raw log's first 120 s: 144 CPU-s with 11,476 reversals, 47.6 filtered with none:
# 0.0084 CPU-s per reversal; rounded up from twice that
CPU_S_PER_REVERSAL = 0.02
# a reversal: a change of more than this each way (half the 0.01 deg count of the log's angle
# sensor; 0.5 rpm; 0.01 km/h), in SI: rad, rad/s, m/s
REVERSAL_STEPS = {"articulation_cmd": math.radians(0.005), "engine_speed": 0.5 * math.pi / 30.0,
                  "speed": 0.01 / 3.6}
MAX_CPU_HOURS = 1.0  # the default bound of simulate and compare (--max-cpu-hours)


def input_reversals(columns: dict[str, np.ndarray]) -> int:
    """The rows where an input (``columns``: name as in :data:`REVERSAL_STEPS`, SI values) changes
    by more than its step and then by more than it back: the corners of sensor noise."""
    total = 0
    for name, step in REVERSAL_STEPS.items():
        x = columns.get(name)
        if x is None or np.size(x) < 3:
            continue
        d = np.diff(np.asarray(x, dtype=np.float64))
        big = np.abs(d) > step
        total += int(np.count_nonzero((d[1:] * d[:-1] < 0) & big[1:] & big[:-1]))
    return total


def estimate_cpu_seconds(cases: Iterable[tuple[str, float, int, int]]) -> float:
    """The CPU seconds of a recorded run of ``cases`` ((architecture name, simulated seconds, cycle
    rows, input reversals) each)."""
    per_s, per_row = max(CPU_S_PER_SIMULATED_S.values()), max(CPU_S_PER_ROW.values())
    return float(sum(CPU_S_PER_SIMULATED_S.get(arch, per_s) * duration + CPU_S_PER_ROW.get(arch, per_row) * rows
                     + CPU_S_PER_REVERSAL * reversals for arch, duration, rows, reversals in cases))


def check_cpu_time(estimate: float, max_cpu_hours: float, how: str) -> None:
    """InputError when ``estimate`` CPU seconds exceed ``max_cpu_hours`` (``how``: how to shorten the run)."""
    if estimate > max_cpu_hours * 3600.0:
        raise InputError(f"the run would take about {estimate / 3600:.2g} CPU-hours (estimated from its cycles, "
                         f"effcompare/bounds.py), more than the bound of {max_cpu_hours:g} "
                         f"CPU-hour{'' if max_cpu_hours == 1 else 's'}: {how}",
                         key="--max-cpu-hours")


def check_cycle_size(duration: float, rows: int, where: str, *, log: bool = False) -> None:
    """InputError unless a cycle of ``duration`` seconds and ``rows`` rows is within the bounds."""
    shorten = ("set a coarser resample_interval, or start/end, in the mapping file" if log
               else "split it into shorter cycle files")
    if not math.isfinite(duration) or duration > MAX_DURATION_S:
        raise InputError(f"the cycle lasts {duration:.6g} s, longer than the {MAX_DURATION_S:.0f} s "
                         f"({MAX_DURATION_S / 3600:.0f} h) a run takes on: {shorten}", file=where, key="time_s")
    if not duration >= MIN_DURATION_S:
        raise InputError(f"the cycle lasts {duration:.6g} s, shorter than {MIN_DURATION_S:g} s: it needs rows that "
                         "span a time", file=where, key="time_s")
    if rows > MAX_ROWS:
        raise InputError(f"the cycle has {rows:,} rows, more than the {MAX_ROWS:,} a run takes on: {shorten}",
                         file=where, key="time_s")


def _nice_ceiling(x: float) -> float:
    """The smallest of 1, 2, 5 x 10^k at or above ``x``."""
    k = math.floor(math.log10(x))
    for m in (1.0, 2.0, 5.0, 10.0):
        v = m * 10.0**k
        if v >= x * (1 - 1e-12):
            return float(f"{v:.12g}")
    return 10.0 ** (k + 1)


def recording_options(options: SolverOptions, duration: float) -> SolverOptions:
    """``options`` (SolverOptions) for a recorded run of a cycle of ``duration`` seconds: the same
    when its samples fit ``MAX_RECORDED_SAMPLES``, else at the coarser ``output_interval`` that
    fits (``max_steps_per_sample`` scaled with it, so that the stall criterion stays
    ``STEPS_PER_SECOND``). Runs without time series are returned as they are."""
    if not options.record or duration / options.output_interval <= MAX_RECORDED_SAMPLES:
        return options
    interval = _nice_ceiling(duration / MAX_RECORDED_SAMPLES)
    steps = max(options.max_steps_per_sample, int(math.ceil(STEPS_PER_SECOND * interval)))
    return dataclasses.replace(options, output_interval=interval, max_steps_per_sample=steps)


def interval_note(requested: float, used: float, longest: float) -> str | None:
    if used == requested:
        return None
    return (f"the time series are recorded every {used:g} s, not {requested:g} s: the longest cycle "
            f"({longest:.6g} s) would need more than {MAX_RECORDED_SAMPLES:,} samples (effcompare/bounds.py); "
            "the integration and the energies are unchanged")


def estimate_bytes(cases: Iterable[tuple[float, int]], options: SolverOptions) -> int:
    """The peak memory of a run of ``cases`` ((duration, rows) each) under ``options``."""
    total = BASE_BYTES
    for duration, rows in cases:
        rows_p = max(512, 1 << (max(int(rows), 1) - 1).bit_length())
        total += BYTES_PER_CYCLE_ROW * rows_p
        if options.record:
            n = max(1, math.ceil(duration / options.output_interval))
            n_p = max(2048, 1 << (n - 1).bit_length())
            total += BYTES_PER_SERIES_VALUE * SERIES_SIGNALS * n_p
    return int(total)


def estimate_sweep_bytes(variants: int, cycles: Iterable[tuple[float, int]], chunk: int, processes: int,
                         *, remote: bool = False) -> int:
    """The peak memory of a sweep of ``variants`` variants on ``cycles`` ((duration, rows) each) in
    chunks of ``chunk``: ``processes`` local processes run the chunks (1: this one; more: this
    one waits while that many workers run them), or a Dask cluster does (``remote``: only the
    rows come here)."""
    cycles = list(cycles)
    longest = max((int(r) for _, r in cycles), default=1)
    rows_p = max(512, 1 << (max(longest, 1) - 1).bit_length())
    per_process = BASE_BYTES + BYTES_PER_CYCLE_ROW * rows_p + BYTES_PER_BATCH_VARIANT * int(chunk)
    runners = 0 if remote else max(1, int(processes))
    here = BASE_BYTES if remote or runners > 1 else 0  # this process, when it does not run chunks itself
    return int(here + runners * per_process + BYTES_PER_SWEEP_ROW * int(variants) * max(1, len(cycles)))


def check_file_import(size: int, where: str, *, log: bool = False) -> None:
    """InputError when reading a cycle file or log of ``size`` bytes would not fit in memory."""
    avail = available_bytes()
    need = IMPORT_BYTES_PER_FILE_BYTE * int(size)
    if avail is not None and need > avail:
        gib = 2.0**30
        how = ("split the log, or export it at a lower rate" if log else "split it into shorter cycle files")
        raise InputError(f"the file is {size / 2**20:.0f} MiB: reading it takes about {need / gib:.1f} GiB of memory "
                         f"and {avail / gib:.1f} GiB is available: {how}", file=where)


def _read_int(path: str) -> int | None:
    try:
        with open(path) as f:
            text = f.read().strip()
    except OSError:
        return None
    return int(text) if text.isdigit() else None


def available_bytes() -> int | None:
    """The memory this process may still take: MemAvailable (/proc/meminfo), or less where a cgroup
    limit (v2 memory.max, v1 memory.limit_in_bytes) minus the cgroup's use is less; None if unknown."""
    avail = None
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    avail = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        avail = None
    for limit_file, usage_file in (("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
                                   ("/sys/fs/cgroup/memory/memory.limit_in_bytes",
                                    "/sys/fs/cgroup/memory/memory.usage_in_bytes")):
        limit, used = _read_int(limit_file), _read_int(usage_file)
        if limit is not None and used is not None and limit < 1 << 60:
            left = max(limit - used, 0)
            avail = left if avail is None else min(avail, left)
    override = os.environ.get("EFFCOMPARE_MEMORY_AVAILABLE", "").strip()  # tests: a machine of that size
    if override.isdigit():
        avail = int(override)
    return avail


def check_memory(estimate: int, how: str) -> None:
    """InputError when ``estimate`` bytes exceed what is available (``how``: how to shorten the run)."""
    avail = available_bytes()
    if avail is not None and estimate > avail:
        gib = 2.0**30
        raise InputError(f"the run would need about {estimate / gib:.1f} GiB of memory and {avail / gib:.1f} GiB is "
                         f"available: {how}", key="memory")
