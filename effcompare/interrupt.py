"""Ctrl-C (SIGINT) and SIGTERM end a command-line run within a second, whatever it is doing.

Python runs its signal handlers in the main thread between two bytecodes, so a run whose main
thread sits in one compiled XLA call (minutes, for a long cycle or a large batch) would not see
a ``KeyboardInterrupt`` until the call returns. Instead the C-level handler's wakeup byte
(``signal.set_wakeup_fd``) is read by a watcher thread, which does not need the main thread:

- it terminates the worker processes this process started (``multiprocessing`` children: the
  pools of ``compare --workers`` and ``size --workers``; they ignore SIGINT themselves, so that
  a Ctrl-C at the terminal, sent to the whole process group, leaves them to their parent);
- it removes the unfinished output (``rundir.abandon``: staging folders, locks, folders made for
  a destination never written; a sweep's finished chunks stay in its state folder to resume);
- it prints one line and ends the process with exit status 128 + the signal (130 for SIGINT).

Installed by ``cli.main`` for the command line only (an in-process caller keeps its own
handlers).
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import multiprocessing.process
    from collections.abc import Iterable
    from concurrent.futures import ProcessPoolExecutor

_INSTALLED = False


def terminate(processes: Iterable[multiprocessing.process.BaseProcess]) -> None:
    """Terminate ``processes`` (multiprocessing processes), then kill any still alive after 1 s."""
    for p in processes:
        try:
            p.terminate()
        except Exception:  # already gone
            pass
    for p in processes:
        p.join(timeout=1.0)
        if p.is_alive():
            try:
                p.kill()
            except Exception:
                pass


def _terminate_children() -> None:
    import multiprocessing

    terminate(multiprocessing.active_children())


def stop(signum: int) -> None:
    """End the process as an interrupted run: children, unfinished output, one line, 128 + signum."""
    from .rundir import abandon

    try:
        # the main thread may react to its ended workers (BrokenProcessPool) before the exit:
        # whatever it prints goes nowhere, the one line below goes to the real stderr
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        sink = open(os.devnull, "w")
        sys.stdout = sys.stderr = sink
        _terminate_children()
        given_up, kept = abandon()
        name = signal.Signals(signum).name
        where = f": nothing was written to {', '.join(str(d) for d in given_up)}" if given_up else ""
        if kept:
            where += f" (the finished chunks stay in {', '.join(str(k) for k in kept)}: the same command resumes)"
        os.write(2, f"effcompare: interrupted by {name}{where}\n".encode("utf-8", "replace"))
    finally:
        os._exit(128 + signum)


def _watch(fd: int) -> None:
    while True:
        try:
            data = os.read(fd, 16)
        except InterruptedError:
            continue
        except OSError:
            return
        for signum in data:
            if signum in (signal.SIGINT, signal.SIGTERM):
                stop(signum)


def install() -> bool:
    """Route SIGINT and SIGTERM to the watcher thread (main thread only; once). False where that
    cannot be done (not the main thread), leaving Python's own handling."""
    global _INSTALLED
    if _INSTALLED:
        return True
    if threading.current_thread() is not threading.main_thread():
        return False
    r, w = os.pipe()
    os.set_blocking(w, False)
    for signum in (signal.SIGINT, signal.SIGTERM):
        # a Python handler that does nothing: the C handler still writes the wakeup byte, and the
        # main thread is not sent a KeyboardInterrupt that would race the watcher's clean-up
        signal.signal(signum, lambda *_: None)
    signal.set_wakeup_fd(w, warn_on_full_buffer=False)
    threading.Thread(target=_watch, args=(r,), name="effcompare-signals", daemon=True).start()
    _INSTALLED = True
    return True


def quiet_resource_tracker() -> None:
    """Start multiprocessing's resource tracker (before a pool makes its semaphores) with its
    leak warning off: when an interrupted run ends its pool, the tracker unlinks the pool's
    semaphores as it should, without a second message after the run's one line."""
    from multiprocessing import resource_tracker

    saved = list(sys.warnoptions)
    sys.warnoptions.append("ignore:resource_tracker:UserWarning")  # passed on as -W to the tracker
    try:
        resource_tracker.ensure_running()
    finally:
        sys.warnoptions[:] = saved


def start_workers(pool: ProcessPoolExecutor) -> None:
    """Start the processes of a spawning ``ProcessPoolExecutor`` now, with SIGINT ignored while
    they start: a spawned interpreter keeps an ignored SIGINT ignored (Python installs its
    KeyboardInterrupt handler only over the default), so a Ctrl-C at the terminal, which reaches
    the whole process group, cannot interrupt a worker while it imports (tracebacks); the parent
    ends them (``stop``). A pool starts all its spawned workers at its first submit."""
    main = threading.current_thread() is threading.main_thread()
    old = signal.getsignal(signal.SIGINT) if main else None
    if main:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        pool.submit(os.getpid)
    finally:
        if main:
            signal.signal(signal.SIGINT, old)


def ignore_in_worker() -> None:
    """A worker process leaves SIGINT to its parent (which terminates it)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
