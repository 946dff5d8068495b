"""Worker processes for the stages that spread work over the CPUs (graph's hub choice, snap's edges): forked, so
they share the parent's corpus and tables instead of copying them, and quiet when the pool closes."""

from __future__ import annotations

import multiprocessing
import os


def default_jobs() -> int:
    """The CPUs this process may run on."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def can_fork() -> bool:
    """Whether this platform forks (the pools below share the parent's memory only then)."""
    return "fork" in multiprocessing.get_all_start_methods()


def fork_pool(jobs: int):
    """A pool of ``jobs`` forked workers that end on the pool's SIGTERM and leave Ctrl-C to the parent."""
    return multiprocessing.get_context("fork").Pool(jobs, initializer=_quiet_worker)


def _quiet_worker() -> None:
    """A forked worker ends on the pool's SIGTERM and leaves Ctrl-C to the parent: the command's own handlers,
    inherited by the fork, printed a traceback from every worker when the pool closed."""
    import signal

    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


__all__ = ["can_fork", "default_jobs", "fork_pool"]
