"""Executors: run independent jobs in-process, in a local pool of worker processes, or on Ray.

An executor takes jobs ``(key, fn, args)`` — ``fn`` a module-level function, ``args`` picklable —
and hands back :class:`Done` records as jobs finish, in completion order. A job that raises, or
whose worker dies (killed, out of memory), comes back as a ``Done`` with ``error`` set: it never
takes other jobs down with it. The experiment runner (:mod:`tbro.experiment`) builds on this.

* ``inline``  — one job at a time in this process (the default; no start-up cost).
* ``process`` — ``workers`` persistent worker processes (``spawn``), one job each at a time; a dead
  worker loses only its own job and is replaced.
* ``ray``     — Ray tasks (``pip install tbro[ray]``): a local Ray instance with ``workers`` CPUs, or
  an existing cluster at ``address``; each task asks for one CPU and is never retried.
"""

from __future__ import annotations

import abc
import multiprocessing as mp
import os
import sys
import traceback
from collections import deque
from collections.abc import Callable, Hashable
from dataclasses import dataclass
from multiprocessing.connection import wait as mp_wait
from typing import Any


@dataclass(frozen=True)
class Done:
    """A finished job: its ``key``, its ``result``, or the ``error`` text if it failed."""

    key: Hashable
    result: Any = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        """True when the job returned (no error)."""
        return self.error is None


class Executor(abc.ABC):
    """Submit jobs; :meth:`wait` blocks until at least one finishes and returns those."""

    name: str = ""

    def __init__(self, workers: int = 1) -> None:
        if int(workers) != workers or workers < 1:
            raise ValueError(f"workers must be a positive integer, got {workers!r}")
        self.workers = int(workers)

    @abc.abstractmethod
    def submit(self, key: Hashable, fn: Callable[..., Any], *args: Any) -> None:
        """Queue ``fn(*args)`` under ``key``."""

    @abc.abstractmethod
    def wait(self) -> list[Done]:
        """Finished jobs (at least one unless nothing is pending; then an empty list)."""

    @property
    @abc.abstractmethod
    def running(self) -> int:
        """Number of jobs started and not yet finished."""

    @property
    @abc.abstractmethod
    def pending(self) -> int:
        """Number of jobs submitted and not yet finished (queued + running)."""

    def close(self) -> None:  # noqa: B027 - optional hook, a no-op for in-process execution
        """Release workers (idempotent)."""

    def __enter__(self) -> Executor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _call(fn: Callable[..., Any], args: tuple) -> tuple[Any, str | None]:
    try:
        return fn(*args), None
    except Exception:  # noqa: BLE001 - any failure of a job is reported as that job's error
        return None, traceback.format_exc()


class InlineExecutor(Executor):
    """Runs each job in this process when :meth:`wait` is called (submission order)."""

    name = "inline"

    def __init__(self, workers: int = 1) -> None:
        super().__init__(1)
        self._queue: deque[tuple[Hashable, Callable[..., Any], tuple]] = deque()

    def submit(self, key, fn, *args):
        self._queue.append((key, fn, args))

    def wait(self):
        if not self._queue:
            return []
        key, fn, args = self._queue.popleft()
        result, error = _call(fn, args)
        return [Done(key, result, error)]

    @property
    def running(self):
        return 0

    @property
    def pending(self):
        return len(self._queue)


def _worker_main(conn: Any, sys_path: list[str]) -> None:
    """Worker loop: receive ``(key, fn, args)``, send back ``(key, result, error)``; ``None`` stops."""
    for p in reversed(sys_path):
        if p not in sys.path:
            sys.path.insert(0, p)
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        key, fn, args = msg
        result, error = _call(fn, args)
        try:
            conn.send((key, result, error))
        except Exception:  # noqa: BLE001 - e.g. an unpicklable result
            conn.send((key, None, traceback.format_exc()))


@dataclass
class _Worker:
    proc: Any
    conn: Any
    key: Hashable | None = None


class ProcessExecutor(Executor):
    """``workers`` spawned worker processes; a job's worker dying fails only that job."""

    name = "process"

    def __init__(self, workers: int = 2) -> None:
        super().__init__(workers)
        self._ctx = mp.get_context("spawn")
        self._queue: deque[tuple[Hashable, Callable[..., Any], tuple]] = deque()
        self._workers: list[_Worker] = []

    def _spawn(self) -> _Worker:
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, args=(child, list(sys.path)), daemon=True)
        # jobs are module-level functions of installed packages: the worker need not (and must
        # not, for a script without a __main__ guard) re-run the caller's __main__ module
        main = sys.modules.get("__main__")
        saved = {k: main.__dict__[k] for k in ("__file__", "__spec__") if main and k in main.__dict__}
        try:
            if main is not None:
                main.__dict__.pop("__file__", None)
                main.__dict__["__spec__"] = None
            proc.start()
        finally:
            if main is not None:
                main.__dict__.pop("__spec__", None)
                main.__dict__.update(saved)
        child.close()
        w = _Worker(proc, parent)
        self._workers.append(w)
        return w

    def _dispatch(self) -> None:
        while self._queue:
            idle = [w for w in self._workers if w.key is None]
            if not idle:
                if len(self._workers) >= self.workers:
                    return
                idle = [self._spawn()]
            key, fn, args = self._queue.popleft()
            w = idle[0]
            w.key = key
            w.conn.send((key, fn, args))

    def submit(self, key, fn, *args):
        self._queue.append((key, fn, args))
        self._dispatch()

    def worker_pids(self) -> dict[Hashable, int]:
        """Running job key -> its worker's process id."""
        return {w.key: w.proc.pid for w in self._workers if w.key is not None}

    def wait(self):
        self._dispatch()
        busy = [w for w in self._workers if w.key is not None]
        if not busy:
            return []
        ready = set(mp_wait([w.conn for w in busy] + [w.proc.sentinel for w in busy]))
        done: list[Done] = []
        for w in busy:
            if w.conn in ready or w.conn.poll():
                try:
                    key, result, error = w.conn.recv()
                except (EOFError, OSError):
                    done.append(self._lost(w))
                    continue
                done.append(Done(key, result, error))
                w.key = None
            elif w.proc.sentinel in ready:
                done.append(self._lost(w))
        self._dispatch()
        return done

    def _lost(self, w: _Worker) -> Done:
        w.proc.join(timeout=5)
        code = w.proc.exitcode
        d = Done(w.key, None, f"worker process {w.proc.pid} died (exit code {code}) while running "
                              f"this job")
        w.conn.close()
        self._workers.remove(w)
        return d

    @property
    def running(self):
        return sum(w.key is not None for w in self._workers)

    @property
    def pending(self):
        return len(self._queue) + self.running

    def close(self):
        for w in self._workers:
            try:
                w.conn.send(None)
            except (OSError, BrokenPipeError):
                pass
        for w in self._workers:
            w.proc.join(timeout=10)
            if w.proc.is_alive():
                w.proc.terminate()
                w.proc.join(timeout=5)
            w.conn.close()
        self._workers = []


def _ray_call(fn: Callable[..., Any], args: tuple, sys_path: list[str]) -> Any:
    for p in reversed(sys_path):
        if p not in sys.path:
            sys.path.insert(0, p)
    return fn(*args)


class RayExecutor(Executor):
    """Ray tasks (one CPU each, no retries) on a local Ray instance or the cluster at ``address``.

    The run folder must be visible to every node (a shared filesystem) on a multi-node cluster.
    """

    name = "ray"

    def __init__(self, workers: int = 2, address: str | None = None) -> None:
        super().__init__(workers)
        try:
            import ray
        except ImportError as exc:
            raise ImportError("the ray executor needs Ray: pip install 'tbro[ray]'") from exc
        self._ray = ray
        self._started = False
        if not ray.is_initialized():
            kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                  "configure_logging": False}
            if address:
                ray.init(address=address, **kw)
            else:
                ray.init(num_cpus=self.workers, object_store_memory=256 * 1024**2, **kw)
            self._started = True
        self._remote = ray.remote(num_cpus=1, max_retries=0)(_ray_call)
        self._refs: dict[Any, Hashable] = {}

    def submit(self, key, fn, *args):
        ref = self._remote.remote(fn, args, list(sys.path))
        self._refs[ref] = key

    def wait(self):
        if not self._refs:
            return []
        ready, _ = self._ray.wait(list(self._refs), num_returns=1)
        done = []
        for ref in ready:
            key = self._refs.pop(ref)
            try:
                done.append(Done(key, self._ray.get(ref)))
            except Exception as exc:  # noqa: BLE001 - task error or a crashed worker
                done.append(Done(key, None, f"{type(exc).__name__}: {exc}"))
        return done

    @property
    def running(self):
        return min(len(self._refs), self.workers)

    @property
    def pending(self):
        return len(self._refs)

    def close(self):
        if self._started and self._ray.is_initialized():
            self._ray.shutdown()
            self._started = False


EXECUTORS: dict[str, type[Executor]] = {
    "inline": InlineExecutor, "process": ProcessExecutor, "ray": RayExecutor}
"""Executors by name (``--executor`` of ``tbro run``)."""


def make_executor(name: str = "inline", workers: int = 1, address: str | None = None) -> Executor:
    """The executor called ``name`` (see :data:`EXECUTORS`) with ``workers`` parallel jobs."""
    if name not in EXECUTORS:
        raise ValueError(f"executor must be one of {sorted(EXECUTORS)}, got {name!r}")
    if address and name != "ray":
        raise ValueError("address is a Ray option (executor='ray')")
    if name == "ray":
        return RayExecutor(workers, address)
    return EXECUTORS[name](workers)


def cpu_count() -> int:
    """CPUs this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1
