"""Independent front-end jobs side by side in forked processes.

- :func:`map_forked`: a list of jobs, one pool per call (SIFT per photo, SfM per focal start, an
  anchored silhouette search's placements);
- :class:`ForkedSlices`: one function on many batches, each split between this process and
  persistent workers (the silhouette search's grid, screen, climbs and refinement: forked once for
  all of them, about 30 ms, where a pool per stage cost 40-50 ms each).

The jobs are CPU-bound Python and pybind11 calls that hold the GIL, so threads do not overlap them
(measured: SIFT of 3 photos in 2 threads took as long as in one); forked processes do, and they
inherit the inputs instead of receiving pickled copies. Only the results travel back. A worker runs
torch on one thread (:func:`_one_thread_in_worker`).
"""

from __future__ import annotations

import multiprocessing
import os
import sys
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


def _one_thread_in_worker() -> None:
    """Run torch single-threaded in a forked worker (one worker per CPU already fills the CPUs): a
    parent that ran torch on several OpenMP threads leaves the child a thread pool that no longer
    exists, and its next parallel region would wait for those threads forever."""
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def _run(index: int):
    _one_thread_in_worker()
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


def _serve(function: Callable, conn) -> None:
    """Loop of a :class:`ForkedSlices` worker: evaluate each part received until ``None`` arrives."""
    _one_thread_in_worker()
    while True:
        try:
            part = conn.recv()
        except EOFError:
            return
        if part is None:
            return
        try:
            reply = (True, function(part))
        except Exception as exc:  # noqa: BLE001 - raised again in the parent
            reply = (False, exc)
        try:
            conn.send(reply)
        except Exception as exc:  # noqa: BLE001 - an unpicklable result or exception
            conn.send((False, RuntimeError(f"a forked worker could not return its result: {exc}")))


class ForkedSlices:
    """One function evaluated on many batches, each split between this process and persistent
    forked workers (a hill climb: hundreds of batched cost evaluations of 5-30 ms each, too short
    for a pool per call).

    ``function(part) -> result`` is inherited by fork (it may be a closure over large inputs); only
    the parts and results travel, pickled, so they should be plain arrays. Use as a context
    manager; :meth:`map` returns ``[function(p) for p in parts]`` with ``parts[0]`` computed here and
    the others by up to ``workers`` workers.

    Convention: ``workers`` None means one per usable CPU besides this process; 0 workers, a platform
    without fork, or a nested use (inside a :func:`map_forked` job) evaluate everything here; a worker
    that died has its parts evaluated here from then on; an exception in a worker is raised here.
    """

    def __init__(self, function: Callable, workers: Optional[int] = None):
        self.function = function
        self.workers = max(0, usable_cpus() - 1 if workers is None else int(workers))
        self._conns: list = []
        self._procs: list = []

    @property
    def parts(self) -> int:
        """How many parts a batch is best split into (this process and its live workers)."""
        return 1 + len(self._conns)

    def __enter__(self) -> "ForkedSlices":
        if self.workers and _JOB is None and "fork" in multiprocessing.get_all_start_methods():
            context = multiprocessing.get_context("fork")
            for _ in range(self.workers):
                ours, theirs = context.Pipe()
                proc = context.Process(target=_serve, args=(self.function, theirs), daemon=True)
                try:
                    proc.start()
                except OSError:
                    ours.close()
                    theirs.close()
                    break
                theirs.close()
                self._conns.append(ours)
                self._procs.append(proc)
        return self

    def map(self, parts: Sequence) -> list:
        if len(parts) - 1 > len(self._conns):
            raise ValueError(f"{len(parts)} parts for {len(self._conns)} workers and this process")
        conns = self._conns[: len(parts) - 1]
        sent = []
        for conn, part in zip(conns, parts[1:]):
            try:
                conn.send(part)
                sent.append(True)
            except OSError:
                sent.append(False)
        results = [self.function(parts[0])]
        replies = []
        for conn, ok in zip(conns, sent):  # every reply is read before anything is raised: the pipes stay in step
            try:
                replies.append(conn.recv() if ok else None)
            except (EOFError, OSError):
                replies.append(None)
        for conn, reply, part in zip(conns, replies, parts[1:]):
            if reply is None:  # the worker died: evaluate here, and stop using it
                self._drop(conn)
                results.append(self.function(part))
            elif reply[0]:
                results.append(reply[1])
            else:
                raise reply[1]
        return results

    def _drop(self, conn) -> None:
        index = self._conns.index(conn)
        self._conns.pop(index).close()
        self._procs.pop(index).join(timeout=1)

    def __exit__(self, *exc) -> bool:
        for conn in self._conns:
            try:
                conn.send(None)
            except OSError:
                pass
            conn.close()
        for proc in self._procs:
            proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
        self._conns, self._procs = [], []
        return False
