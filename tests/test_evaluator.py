"""The evaluator's scheduling of tasks beside the evaluations: :meth:`Evaluator.offer`."""

from __future__ import annotations

import os
import time

from pyidapbc.search.evaluator import Evaluator


def _pid_after(problem: object, delay: float) -> int:
    """A task: the pid of the process that ran it, after ``delay`` seconds."""
    time.sleep(delay)
    return os.getpid()


def test_an_offer_goes_to_an_idle_worker_or_is_run_here():
    """Before: the search's figures went to a worker only if an export had ended; with both
    workers busy they queued behind them and this process waited, and with a worker idle
    but no export ended they were drawn here while that worker idled."""
    with Evaluator("problem", 2) as ev:  # type: ignore[arg-type] - any picklable object
        busy = [ev.submit(_pid_after, 1.0) for _ in range(2)]
        late = ev.offer(_pid_after, 0.0)  # both workers busy for 1 s: runs here at get()
        assert late.get() == os.getpid() and late.sent is None
        time.sleep(0.3)
        assert late.sent is None  # taken here: never sent as well
        assert all(job.get() != os.getpid() for job in busy)
        one = ev.submit(_pid_after, 3.0)  # one worker busy, one idle: sent to the idle one
        sent = ev.offer(_pid_after, 0.0)
        t0 = time.perf_counter()
        while sent.sent is None and time.perf_counter() - t0 < 10:
            time.sleep(0.01)
        assert sent.get() not in (os.getpid(), None) and sent.sent is not None
        assert not one.done()  # it did not wait for the busy worker
        two = [ev.offer(_pid_after, 1.5) for _ in range(2)]  # one idle worker: one of them
        time.sleep(0.3)
        assert sum(o.sent is not None for o in two) == 1
        waiting = sorted(two, key=lambda o: o.sent is not None)  # the unsent one first
        assert [o.get() == os.getpid() for o in waiting] == [True, False]
    serial = Evaluator("problem", 1)  # type: ignore[arg-type]
    assert serial.offer(_pid_after, 0.0).get() == os.getpid()
