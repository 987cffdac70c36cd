"""Evaluate batches of designs serially, in worker processes, or on a Dask cluster.

Each process holds one :class:`DesignProblem` (one FMU instance), rebuilt from the pickled
problem of the caller.  Results come back in the order of the inputs and every evaluation is
a pure function of its decision vector, so a parallel or distributed run gives exactly the
results of a serial one.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections.abc import Sequence
from functools import partial
from pathlib import Path

import numpy as np

from .problem import DesignProblem, Evaluation

_WORKER: DesignProblem | None = None
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _init_worker(problem: DesignProblem) -> None:
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent handles Ctrl-C
    _WORKER = problem  # unpickled: its own FMU instance


def _evaluate(v: np.ndarray, inner: bool | None = None) -> Evaluation:
    assert _WORKER is not None
    return _WORKER.evaluate(v, inner)


class Evaluator:
    """Maps decision vectors to :class:`Evaluation` s; use as a context manager."""

    def __init__(self, problem: DesignProblem, workers: int = 1,
                 dask_address: str | None = None) -> None:
        self.workers = max(1, workers)
        self.dask_address = dask_address
        self._pool = None
        self._client = None
        self.local = problem  # serial path, seeds and refinement

    def __enter__(self) -> Evaluator:
        if self.dask_address:
            from dask.distributed import Client

            self._client = Client(self.dask_address)
            # one copy per worker, deserialised (and its FMU opened) once
            self._problem = self._client.scatter(self.local, broadcast=True, hash=False)
        elif self.workers > 1:
            ctx = mp.get_context("spawn")
            # one BLAS thread per worker: the workers already fill the cores
            saved = {k: os.environ.get(k) for k in _THREAD_VARS}
            os.environ.update({k: "1" for k in _THREAD_VARS})
            try:
                self._pool = ctx.Pool(self.workers, initializer=_init_worker,
                                      initargs=(self.local,))
            finally:
                for k, v in saved.items():
                    if v is None:
                        os.environ.pop(k, None)
                    else:
                        os.environ[k] = v
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Stop the workers (the problem itself belongs to the caller)."""
        if self._pool is not None:
            self._pool.terminate()
            self._pool.join()
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def worker_cpu(self) -> float:
        """CPU seconds the worker processes have used so far (Linux ``/proc``; 0 elsewhere
        and for Dask), for the per-phase timings of a study."""
        total = 0.0
        for proc in getattr(self._pool, "_pool", None) or []:
            try:
                fields = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            total += (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        return total

    def map(self, vectors: Sequence[np.ndarray], inner: bool | None = None) -> list[Evaluation]:
        """Evaluate in order; ``inner`` overrides ``search.inner_least_squares``."""
        vectors = [np.asarray(v, dtype=float) for v in vectors]
        if self._client is not None:
            futures = self._client.map(_dask_evaluate, vectors, problem=self._problem,
                                       inner=inner, pure=False)
            return self._client.gather(futures)
        if self._pool is not None:
            chunk = max(1, len(vectors) // (4 * self.workers))
            return self._pool.map(partial(_evaluate, inner=inner), vectors, chunksize=chunk)
        return [self.local.evaluate(v, inner) for v in vectors]


def _dask_evaluate(v: np.ndarray, problem: DesignProblem,
                   inner: bool | None = None) -> Evaluation:
    """On a Dask worker: the problem arrives pickled (its FMU instance is opened on arrival);
    Dask keeps one deserialised copy per worker for a scattered or repeated argument."""
    return problem.evaluate(v, inner)
