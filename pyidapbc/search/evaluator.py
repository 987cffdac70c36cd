"""Evaluate batches of designs serially, in worker processes, or on a Dask cluster.

Each process holds one :class:`DesignProblem` (one FMU instance), rebuilt from the pickled
problem of the caller.  Results come back in the order of the inputs and every evaluation is
a pure function of its decision vector, so a parallel or distributed run gives exactly the
results of a serial one.

Ctrl-C (which a terminal sends to the whole process group) is handled by the caller alone:
worker processes start with SIGINT blocked, then ignored, so none prints a traceback,
and an interrupted caller kills them at once (:meth:`Evaluator.close` with ``abort``).  A
worker that dies (SIGTERM, SIGKILL, out of memory) breaks the pool: the caller gets one line,
never a hang (``concurrent.futures`` handles dead workers; ``multiprocessing.Pool`` waits
forever for a queue lock that a killed worker held).
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing as mp
import os
import pickle
import signal
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from functools import partial
from multiprocessing import resource_tracker
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..env import tune_gc
from ..errors import UserError, deferred_signals
from ..scratch import scratch_dir, sweep
from .problem import DesignProblem, Evaluation

if TYPE_CHECKING:
    from dask.distributed import Client

_WORKER: DesignProblem | None = None
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _init_worker(path: str, ready: Any, modules: tuple[str, ...] = ()) -> None:
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    # blocked while the parent started this process (deferred_signals): SIGTERM (and a
    # killed pool's terminate()) ends it again, by the default action
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    tune_gc()
    # started before the parent has built the problem (Evaluator.start): import what the
    # problem needs meanwhile, then wait for it (and end if the parent is gone)
    for name in ("scipy.linalg", *modules):
        importlib.import_module(name)
    parent = os.getppid()
    while not ready.wait(1.0):
        if os.getppid() != parent:
            os._exit(0)
    # the problem comes through a private file, not the start-up pipe: a start-up message
    # larger than the pipe holds would keep the parent waiting until this process has
    # imported everything, one worker after the other
    _WORKER = pickle.loads(Path(path).read_bytes())  # its own FMU instance


def _ready() -> None:
    """A no-op task: submitting it starts the worker processes."""


def _evaluate(v: np.ndarray, inner: bool | None = None) -> Evaluation:
    assert _WORKER is not None
    return _WORKER.evaluate(v, inner)


def _call(fn: Callable[..., Any], args: tuple) -> Any:
    assert _WORKER is not None
    return fn(_WORKER, *args)


class _Later:
    """The handle of :meth:`Evaluator.submit` without workers: computed at ``get()``."""

    def __init__(self, fn: Callable[..., Any], problem: DesignProblem, args: tuple) -> None:
        self.fn, self.problem, self.args = fn, problem, args

    def get(self) -> Any:
        if not hasattr(self, "_result"):  # computed once, like a future's result
            self._result = self.fn(self.problem, *self.args)
        return self._result

    def done(self) -> bool:
        """Whether ``get()`` returns at once (it has been called)."""
        return hasattr(self, "_result")


class _Running:
    """The handle of :meth:`Evaluator.submit` in a worker: ``get()`` waits for the result."""

    def __init__(self, future: Future) -> None:
        self.future = future

    def done(self) -> bool:
        """Whether the worker has finished."""
        return self.future.done()

    def get(self) -> Any:
        try:
            return self.future.result()
        except BrokenProcessPool:
            raise UserError("a worker process died (killed, or out of memory): fewer "
                            "--workers or a smaller problem") from None


class _Offer:
    """The handle of :meth:`Evaluator.offer`: ``fn`` goes to the first worker that becomes
    idle, unless ``get()`` comes first and runs it here."""

    POLL = 0.05  # seconds between looks at the workers (a done callback would be exact)

    def __init__(self, evaluator: Evaluator, fn: Callable[..., Any], args: tuple) -> None:
        self.evaluator, self.fn, self.args = evaluator, fn, args
        self.sent: _Running | None = None  # in a worker
        self._taken = False  # here
        self._lock = threading.Lock()
        if evaluator.processes:  # else get() runs it here
            threading.Thread(target=self._dispatch, name="offer", daemon=True).start()

    def _dispatch(self) -> None:
        while True:
            with self._lock:
                if self._taken or not self.evaluator.processes:
                    return
                self.sent = self.evaluator._submit_if_idle(self.fn, self.args)
                if self.sent is not None:
                    return
            time.sleep(self.POLL)

    def get(self) -> Any:
        """The result: from the worker that took it (waits), else computed here now."""
        with self._lock:
            self._taken = self.sent is None
        if self.sent is not None:
            return self.sent.get()
        if not hasattr(self, "_result"):  # computed once, like a future's result
            self._result = self.fn(self.evaluator.local, *self.args)
        return self._result


class Evaluator:
    """Maps decision vectors to :class:`Evaluation` s; use as a context manager.  ``problem``
    may come later (:meth:`start`, then :meth:`attach`): the worker processes then start
    (and import) while this process builds it."""

    def __init__(self, problem: DesignProblem | None, workers: int = 1,
                 dask_address: str | None = None) -> None:
        self.workers = max(1, workers)
        self.dask_address = dask_address
        self._pool: ProcessPoolExecutor | None = None
        self._client: Client | None = None
        self._scratch: contextlib.ExitStack | None = None
        self._futures: list[Future] = []  # of submit(): close() waits for none of them
        self._lock = threading.Lock()
        self._local = problem  # serial path, seeds and refinement
        self._path: Path | None = None  # the pickled problem the workers load
        self._ready: Any = None  # set when the file is written

    @property
    def local(self) -> DesignProblem:
        """The problem of this process (the serial path, seeds and refinement)."""
        if self._local is None:
            raise RuntimeError("Evaluator: no problem attached yet")
        return self._local

    def start(self, modules: Sequence[str] = ()) -> Evaluator:
        """Start the local worker processes now, before the problem is given
        (:meth:`attach`): they import meanwhile, ``modules`` too (those of the objects the
        problem holds, e.g. its study's).  Nothing for Dask or one worker."""
        if self.dask_address or self.workers <= 1 or self._pool is not None:
            return self
        ctx = mp.get_context("spawn")
        # one BLAS thread per worker: the workers already fill the cores
        saved = {k: os.environ.get(k) for k in _THREAD_VARS}
        os.environ.update({k: "1" for k in _THREAD_VARS})
        # the problem goes to the workers through a private file, not the start-up pipe
        self._scratch = contextlib.ExitStack()
        self._path = self._scratch.enter_context(scratch_dir("workers")) / "problem.pickle"
        self._ready = ctx.Event()
        # the workers inherit a blocked SIGINT and SIGTERM (fork and exec keep the signal
        # mask) and ignore SIGINT from their initializer on, so that a Ctrl-C while they
        # start (and import numpy, ...) is no KeyboardInterrupt traceback in each of them;
        # here it takes effect once they exist.  (SIG_IGN here instead lost a Ctrl-C that
        # another thread took, and multiprocessing's resource tracker *unblocks* SIGINT
        # when it starts: hence it starts first.)
        resource_tracker.ensure_running()
        try:
            with deferred_signals():
                self._pool = ProcessPoolExecutor(self.workers, mp_context=ctx,
                                                 initializer=_init_worker,
                                                 initargs=(str(self._path), self._ready,
                                                           tuple(modules)))
                for _ in range(self.workers):  # each submit starts a worker (while none
                    self._pool.submit(_ready)  # is idle): all of them now, SIGINT blocked
        except BaseException:  # Ctrl-C while they started: none is left waiting
            self.close(abort=True)
            raise
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
        return self

    def attach(self, problem: DesignProblem) -> None:
        """Give the (started) workers their problem."""
        self._local = problem
        if self._path is not None and not self._ready.is_set():
            tmp = self._path.with_name(".problem.pickle")
            tmp.write_bytes(pickle.dumps(problem, protocol=pickle.HIGHEST_PROTOCOL))
            tmp.replace(self._path)
            self._ready.set()

    def __enter__(self) -> Evaluator:
        if self.dask_address:
            from dask.distributed import Client

            self._client = Client(self.dask_address)
            # one copy per worker, deserialised (and its FMU opened) once
            self._problem = self._client.scatter(self.local, broadcast=True, hash=False)
        elif self.workers > 1:
            self.start()
            self.attach(self.local)
        return self

    def __exit__(self, exc_type: object, *exc: object) -> None:
        self.close(abort=exc_type is not None)

    def close(self, abort: bool = False) -> None:
        """Stop the workers (the problem itself belongs to the caller); ``abort`` (an
        interruption or error) kills them instead of letting them finish their tasks.  A
        worker keeps nothing of its own (results come back to the caller, its files are the
        caller's scratch folder and the FMU cache), so once no task is left the idle workers
        are killed too, instead of waiting for each interpreter to tear down its modules."""
        if self._pool is not None:
            with self._lock:
                pool, self._pool = self._pool, None
            idle = not any(not f.done() for f in self._futures)
            killed = False
            if abort or idle:
                for proc in list((getattr(pool, "_processes", None) or {}).values()):
                    if proc.is_alive():
                        proc.kill()
                        killed = True
            pool.shutdown(wait=True, cancel_futures=True)
            if killed:  # what a killed worker had under way (e.g. reading its Modelica twin)
                sweep(Path(tempfile.gettempdir()))
        if self._scratch is not None:
            self._scratch.close()
            self._scratch = None
            self._path = None
        if self._client is not None:
            self._client.close()
            self._client = None

    @property
    def processes(self) -> bool:
        """Whether :meth:`submit` runs in worker processes."""
        return self._pool is not None

    def submit(self, fn: Callable[..., Any], *args: Any) -> Any:
        """Run ``fn(problem, *args)`` (``fn`` a module-level function) in a worker process on
        its own copy of the problem, while this process goes on; returns a handle whose
        ``get()`` waits for the result (and raises what ``fn`` raised).  Without worker
        processes ``fn`` runs here, at ``get()``."""
        with self._lock:  # also from threads (the long runs', offers)
            if self._pool is not None:
                return self._submit(fn, args)
        return _Later(fn, self.local, args)

    def _submit(self, fn: Callable[..., Any], args: tuple) -> _Running:
        assert self._pool is not None  # the caller holds self._lock
        future = self._pool.submit(_call, fn, args)
        self._futures = [f for f in self._futures if not f.done()] + [future]
        return _Running(future)

    def _submit_if_idle(self, fn: Callable[..., Any], args: tuple) -> _Running | None:
        """:meth:`submit` if a worker has no task (else None), in one step."""
        with self._lock:
            if self._pool is None or sum(not f.done() for f in self._futures) >= self.workers:
                return None
            return self._submit(fn, args)

    def offer(self, fn: Callable[..., Any], *args: Any) -> _Offer:
        """Like :meth:`submit`, but ``fn`` waits for a worker that is idle (one busy with
        another task would make this process wait behind it), and the handle's ``get()``
        runs ``fn`` here if none has taken it by then."""
        return _Offer(self, fn, args)

    def map(self, vectors: Sequence[np.ndarray], inner: bool | None = None) -> list[Evaluation]:
        """Evaluate in order; ``inner`` overrides ``search.inner_least_squares``."""
        vectors = [np.asarray(v, dtype=float) for v in vectors]
        if self._client is not None:
            futures = self._client.map(_dask_evaluate, vectors, problem=self._problem,
                                       inner=inner, pure=False)
            return self._client.gather(futures)
        if self._pool is not None:
            chunk = max(1, len(vectors) // (4 * self.workers))
            try:
                return list(self._pool.map(partial(_evaluate, inner=inner), vectors,
                                           chunksize=chunk))
            except BrokenProcessPool:
                raise UserError("an evaluation worker process died (killed, or out of "
                                "memory): fewer --workers or a smaller problem") from None
        return [self.local.evaluate(v, inner) for v in vectors]


def _dask_evaluate(v: np.ndarray, problem: DesignProblem,
                   inner: bool | None = None) -> Evaluation:
    """On a Dask worker: the problem arrives pickled (its FMU instance is opened on arrival);
    Dask keeps one deserialised copy per worker for a scattered or repeated argument."""
    return problem.evaluate(v, inner)
