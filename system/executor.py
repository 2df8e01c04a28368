"""The task machinery of sweeps, reliability chains and the campaign's parallel phase.

A task is a function and its arguments, run on a local process pool (:class:`LocalExecutor`) or
an existing Dask cluster (:class:`DaskExecutor`), with the same results bit for bit. The FMUs
travel with the tasks as bytes (:func:`ship_fmus`) and are written once per content hash on the
worker (:func:`worker_system`), so a cluster needs no shared disk. :func:`run_tasks` streams each
finished task's rows to ``<id>.csv`` atomically, skips the tasks already on disk (resume), and
retries once a task whose worker died.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import hashlib
import os
import sys
import tempfile
import threading
from pathlib import Path

from system.atomic import atomic_path, write_rows


class ExecutorError(RuntimeError):
    """An executor cannot be set up (e.g. the Dask scheduler cannot be reached)."""


# ----------------------------------------------------------------------------- the FMUs

ENGINE = "engine"  # the key of the native engine's library among the shipped files


def ship_fmus(plant_fmu: Path, detector_fmu: Path, engine: str = "fmpy") -> dict[str, bytes]:
    """The FMUs' bytes, as the tasks carry them; with ``engine="native"`` also the native
    engine's library (system.batch), found beside the plant FMU."""
    fmus = {"GatePlant": Path(plant_fmu).read_bytes(), "FeekfDetector": Path(detector_fmu).read_bytes()}
    if engine == "native":
        from system.batch import library_beside

        fmus[ENGINE] = library_beside(plant_fmu).read_bytes()
    return fmus


def fmus_digest(fmus: dict[str, bytes]) -> str:
    """A hash of the FMUs a task runs, part of its id: a rebuilt FMU invalidates finished tasks.
    The engine is left out: both give the same rows (tests/test_engine.py), so a run resumed
    with the other engine keeps its finished tasks."""
    h = hashlib.sha256()
    for name in sorted(set(fmus) - {ENGINE}):
        h.update(name.encode() + hashlib.sha256(fmus[name]).digest())
    return h.hexdigest()[:16]


_LOCAL = threading.local()  # one GateSystem per worker thread (Dask workers may run threads)
_FMU_CACHE = Path(tempfile.gettempdir()) / "feekf-sweep-fmus"
CRASH_ONCE_ENV = "FEEKF_SWEEP_CRASH_ONCE"  # fault injection for the tests: see _maybe_crash


def ship_file(blob: bytes, name: str) -> Path:
    """A file shipped with a task, written once per content hash on this machine; its path."""
    path = _FMU_CACHE / hashlib.sha256(blob).hexdigest()[:16] / name
    if not path.exists():
        with atomic_path(path, path.suffix) as tmp:
            tmp.write_bytes(blob)
    return path


def _materialise(fmus: dict[str, bytes]) -> dict[str, Path]:
    """Writes the FMUs shipped with a task to this machine's cache, once per content hash."""
    from system.batch import LIBRARY

    return {name: ship_file(blob, LIBRARY if name == ENGINE else f"{name}.fmu")
            for name, blob in fmus.items()}


def worker_system(fmus: dict[str, bytes]):
    """This worker thread's GateSystem on the shipped FMUs, kept from task to task; on the
    native engine if its library was shipped (:func:`ship_fmus`)."""
    from system.simulation import GateSystem

    paths = _materialise(fmus)
    key = tuple(sorted((k, str(v)) for k, v in paths.items()))
    if getattr(_LOCAL, "key", None) != key:
        if getattr(_LOCAL, "system", None) is not None:
            _LOCAL.system.close()
        engine = "native" if ENGINE in paths else "fmpy"
        _LOCAL.system = GateSystem(paths["GatePlant"], paths["FeekfDetector"], engine=engine,
                                   engine_library=paths.get(ENGINE))
        _LOCAL.key = key
    return _LOCAL.system


def warm_up(fmus: dict[str, bytes]) -> None:
    """Loads this worker's GateSystem on the shipped FMUs (:func:`worker_system`) ahead of the
    tasks that need it, e.g. while the campaign learns its signature."""
    worker_system(fmus)


def worker_traces():
    """This worker thread's plant recordings (system.simulation.TraceCache), kept from task to
    task: a sweep of detector parameters replays them instead of simulating the plant again."""
    if getattr(_LOCAL, "traces", None) is None:
        from system.simulation import TraceCache

        _LOCAL.traces = TraceCache()
    return _LOCAL.traces


def maybe_crash(pid: str) -> None:
    """If $FEEKF_SWEEP_CRASH_ONCE names a folder, the first attempt of each point kills its worker."""
    folder = os.environ.get(CRASH_ONCE_ENV)
    if folder:
        marker = Path(folder) / pid
        if not marker.exists():
            marker.parent.mkdir(parents=True, exist_ok=True)
            marker.touch()
            os._exit(70)



# ----------------------------------------------------------------------------- executors

class LocalExecutor:
    """A process pool on this machine; rebuilt if a worker dies."""

    def __init__(self, workers: int | None):
        import multiprocessing

        self.workers = workers or os.cpu_count() or 1
        self._context = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
        self._pool = None

    def submit(self, fn, *args):
        if self._pool is None:
            self._pool = cf.ProcessPoolExecutor(self.workers, mp_context=self._context)
        return self._pool.submit(fn, *args)

    def is_worker_death(self, error: BaseException) -> bool:
        if isinstance(error, cf.process.BrokenProcessPool):
            if self._pool is not None:
                self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
            return True
        return False

    def as_completed(self, futures):
        return cf.as_completed(futures)

    def close(self):
        if self._pool is not None:
            self._pool.shutdown()


class DaskExecutor:
    """An existing Dask distributed cluster, reached through its scheduler address."""

    def __init__(self, address: str):
        try:
            from distributed import Client
        except ImportError:
            raise ExecutorError("--scheduler needs dask.distributed: pip install -e '.[dask]'") from None
        try:
            self.client = Client(address, timeout="10s")
        except OSError as error:
            raise ExecutorError(f"cannot reach the Dask scheduler at {address}: {error}") from None

    def submit(self, fn, *args):
        return self.client.submit(fn, *args, pure=False, retries=0)

    def is_worker_death(self, error: BaseException) -> bool:
        from distributed import KilledWorker

        return isinstance(error, KilledWorker) or "worker" in type(error).__name__.lower()

    def as_completed(self, futures):
        from distributed import as_completed

        return as_completed(futures)

    def close(self):
        self.client.close()



def make_executor(workers: int | None, scheduler: str | None):
    """A DaskExecutor on `scheduler` if given, else a LocalExecutor of `workers` processes."""
    return DaskExecutor(scheduler) if scheduler else LocalExecutor(workers)


# ------------------------------------------------------------------------------- tasks

def read_rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def each_completed(executor, submit, indices, describe, log, keep_going: bool):
    """Yields ``(i, result, error)`` for every task index as its future completes.

    ``submit(i)`` starts task i. A task that fails is retried once; when its worker died, every
    other pending task is submitted again too (a dead pool takes them with it). A second failure,
    or with ``keep_going`` false any failure that is not a worker death, is raised, unless
    ``keep_going``: then it is logged and yielded as ``(i, None, error)``.
    """
    retried: set[int] = set()
    pending = {submit(i): i for i in indices}
    while pending:
        for future in executor.as_completed(list(pending)):
            i = pending.pop(future)
            try:
                result = future.result()
            except BaseException as error:  # noqa: BLE001 - reported, retried once
                died = executor.is_worker_death(error)
                if not (died or keep_going):
                    raise
                what = "its worker died" if died else f"{type(error).__name__}: {error}"
                if i not in retried:
                    retried.add(i)
                    log(f"{describe(i)}: {what}; retrying once")
                    if died:
                        for other in list(pending):
                            j = pending.pop(other)
                            pending[submit(j)] = j
                    pending[submit(i)] = i
                elif keep_going:
                    log(f"{describe(i)}: {what} again; giving up on it")
                    yield i, None, error
                else:
                    raise
                break  # the set of futures changed: wait on the new set
            yield i, result, None


def run_tasks(fn, tasks: list[tuple], ids: list[str], points_dir: Path, executor, fmus: dict,
              progress: bool = True, log=None, desc: str = "points") -> list[str]:
    """Runs ``fn(*task, fmus)`` for every task not yet in `points_dir`; returns the failed ids.

    The shared machinery of sweeps and reliability campaigns: each finished task's rows are
    written to ``points_dir/<id>.csv`` at once (atomically), tasks already there are skipped, a
    task that fails is retried once, and a tqdm bar shows tasks done, rate and ETA.
    """
    from tqdm import tqdm

    log = log or (lambda line: print(line, file=sys.stderr))
    points_dir.mkdir(parents=True, exist_ok=True)
    todo = [i for i, pid in enumerate(ids) if not (points_dir / f"{pid}.csv").exists()]
    if len(todo) < len(ids):
        log(f"resuming: {len(ids) - len(todo)} of {len(ids)} points already done in {points_dir}")
    failed: list[str] = []
    with tqdm(total=len(ids), initial=len(ids) - len(todo), desc=desc, unit="point",
              disable=not progress) as bar:
        for i, rows, error in each_completed(
                executor, lambda i: executor.submit(fn, *tasks[i], fmus), todo,
                lambda i: f"point {ids[i]} {tasks[i][-1]}", log, keep_going=True):
            if error is None:
                write_rows(points_dir / f"{ids[i]}.csv", rows)
            else:
                failed.append(ids[i])
            bar.update(1)
    return failed


def collect(ids: list[str], points_dir: Path, target: Path) -> list[dict]:
    """Concatenates the finished tasks' rows, in task order, into `target` (atomically)."""
    rows = [row for pid in ids if (points_dir / f"{pid}.csv").exists()
            for row in read_rows(points_dir / f"{pid}.csv")]
    write_rows(target, rows)
    return rows


def run_in_order(executor, fn, tasks: list[tuple], progress: bool = True, desc: str = "tasks",
                 log=None) -> list:
    """``fn(*task)`` for every task on `executor`; the results in task order.

    For work whose results are kept in memory (the campaign's parallel phase) rather than
    streamed to disk as :func:`run_tasks` does. A task whose worker dies is run once more; any
    other error is raised.
    """
    from tqdm import tqdm

    log = log or (lambda line: print(line, file=sys.stderr))
    results: list = [None] * len(tasks)
    with tqdm(total=len(tasks), desc=desc, disable=not progress) as bar:
        for i, result, _ in each_completed(executor, lambda i: executor.submit(fn, *tasks[i]),
                                           range(len(tasks)), lambda i: f"{desc} task {i}", log,
                                           keep_going=False):
            results[i] = result
            bar.update(1)
    return results
