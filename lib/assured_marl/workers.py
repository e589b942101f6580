"""Process pools whose workers die with their parent.

A worker forked by :class:`~concurrent.futures.ProcessPoolExecutor` would outlive a parent
killed with ``kill -9`` (what the OOM killer does), holding the caller's pipes open. Each worker
here asks Linux to kill it when its parent dies (``PR_SET_PDEATHSIG``), ends on SIGTERM as a
process does by default (not through the parent's handler, which it inherited), and leaves
Ctrl-C to the parent, which stops the pool itself. Pools are capped at the CPU count.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from concurrent.futures import ProcessPoolExecutor

PR_SET_PDEATHSIG = 1
"""``prctl`` option: the signal a process gets when its parent dies (linux/prctl.h)."""


def _die_with_parent(parent: int, forked: bool) -> None:
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent turns Ctrl-C into a clean stop
    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
        except (OSError, AttributeError):
            pass
    if forked and os.getppid() != parent:  # the parent died before prctl took hold
        os._exit(1)


def capped_workers(requested: int | None, flag: str = "--workers") -> int:
    """``requested`` workers, at most the CPU count (with a warning on stderr when capped)."""
    cpus = os.cpu_count() or 1
    if requested is None:
        return cpus
    if requested > cpus:
        print(f"warning: {flag}: {requested} is more than the {cpus} CPUs here; using {cpus}", file=sys.stderr)
        return cpus
    return requested


def worker_pool(workers: int, context: str | None = None) -> ProcessPoolExecutor:
    """A process pool of ``workers`` processes that die with this one (see the module docstring);
    ``context`` names a start method (``"fork"``: the workers inherit the parent's memory).

    On Linux the default is ``fork``, named rather than left to ``multiprocessing``: a process
    that was itself started by a fork server or by spawning has that method as its default, and
    its workers would then be the server's children, not its own (``make bench`` runs each case
    so, and its compositional rows died at their first pool)."""
    method = context or ("fork" if sys.platform.startswith("linux") else None)
    mp_context = multiprocessing.get_context(method) if method else None
    forked = (mp_context or multiprocessing.get_context()).get_start_method() == "fork"
    return ProcessPoolExecutor(
        max_workers=workers, mp_context=mp_context, initializer=_die_with_parent, initargs=(os.getpid(), forked)
    )


def stop_workers(executor: ProcessPoolExecutor) -> None:
    """Cancel what has not started and end the pool's processes now, not when they finish."""
    processes = list(getattr(executor, "_processes", {}).values())
    executor.shutdown(wait=False, cancel_futures=True)
    for p in processes:
        p.terminate()
    for p in processes:
        p.join(timeout=5)
