"""Independent front-end jobs side by side in forked processes (SIFT per photo, SfM per focal start).

The jobs are CPU-bound Python and pybind11 calls that hold the GIL, so threads do not overlap them
(measured: SIFT of 3 photos in 2 threads took as long as in one); forked processes do, and they
inherit the inputs instead of receiving pickled copies. Only the results travel back.
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Callable, List, Optional, Sequence, TypeVar

Item = TypeVar("Item")
Result = TypeVar("Result")

_JOB: Optional[tuple] = None
"""``(function, items)`` of the running :func:`map_forked`, read by its forked workers."""


def usable_cpus() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one, e.g. under ``taskset``)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def pool_size(items: int, cpus: int) -> int:
    """Forked workers for ``items`` long, similar jobs on ``cpus`` CPUs (SIFT of whole photos).

    One per CPU, at most one per job; but where the jobs fit in two rounds and the second would leave
    a CPU idle (3 jobs on 2 CPUs), all of them at once: the OS then shares the CPUs among them, so
    three equal jobs end after about 1.5 job-times instead of 2. Measured on 2 cores, SIFT of 3 photos
    at 706 px: 0.88x the time; with an even number of photos (12, 24) an extra worker cost 5%, so it
    is not added there. Short jobs (0.1-0.3 s) gained nothing from it.

    Convention: fewer than one CPU counts as one; no job gives 0.
    """
    cpus = max(1, int(cpus))
    if items <= 0:
        return 0
    if cpus < items < 2 * cpus and items % cpus:
        return items
    return min(items, cpus)


def _run(index: int):
    function, items = _JOB
    return function(items[index])


def map_forked(function: Callable[[Item], Result], items: Sequence[Item], workers: Optional[int] = None) -> List[Result]:
    """``[function(item) for item in items]``, computed in up to ``workers`` forked processes.

    ``function`` may be a closure: workers inherit it by fork and receive only an index; each result
    must pickle. ``workers`` None: one per usable CPU; never more than there are items.

    Convention: one worker, one item, a platform without fork, or a nested call (inside a worker)
    run here in order; so does a pool whose worker died (the jobs are then run again here, so a
    result is never lost to a crash of the pool).
    """
    global _JOB
    count = min(len(items), workers or usable_cpus())
    if count < 2 or _JOB is not None or "fork" not in multiprocessing.get_all_start_methods():
        return [function(item) for item in items]
    _JOB = (function, items)
    try:
        with ProcessPoolExecutor(count, mp_context=multiprocessing.get_context("fork")) as pool:
            return list(pool.map(_run, range(len(items))))
    except (BrokenProcessPool, OSError):
        pass
    finally:
        _JOB = None
    return [function(item) for item in items]
