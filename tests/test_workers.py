"""The forked workers behind `simulate --jobs`: order, errors, and stopping that cannot hang."""

import os
import signal
import time

import pytest

from turbid3d_cli.stages import workers as workers_mod
from turbid3d_cli.stages.workers import ForkWorkers, WorkerError


def _square_slowly(x):
    time.sleep(0.002)
    return x * x


def _gone(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def test_answers_come_in_task_order_from_every_worker():
    with ForkWorkers(_square_slowly, 3) as w:
        pids = w.pids
        got = list(w.imap(range(50)))
    assert got == [x * x for x in range(50)]
    assert len(set(pids)) == 3 and all(_gone(p) for p in pids)


def test_an_unfinished_map_is_killed_when_left_not_waited_for():
    for _ in range(10):  # the hang it replaces came about one time in ten
        w = ForkWorkers(_square_slowly, 2)
        pids = w.pids
        it = w.imap(range(10_000))
        assert [next(it) for _ in range(3)] == [0, 1, 4]
        t0 = time.monotonic()
        w.kill()
        assert time.monotonic() - t0 < 2.0
        assert all(_gone(p) for p in pids)
    w = ForkWorkers(_square_slowly, 2)  # close() with answers still due must not wait
    pids = w.pids
    it = w.imap(range(10_000))
    next(it)
    w.close()
    assert all(_gone(p) for p in pids)


def test_a_worker_that_raises_raises_its_exception_with_the_traceback_as_cause():
    with pytest.raises(ZeroDivisionError) as info:
        with ForkWorkers(lambda x: 1 / x, 2) as w:
            list(w.imap([1, 2, 0, 3]))
    assert "1 / x" in str(info.value.__cause__)  # the worker's line


class _Unpicklable(Exception):
    def __reduce__(self):
        raise TypeError("not picklable")


def _raise_unpicklable(x):
    raise _Unpicklable("deep inside")


def test_an_exception_that_does_not_pickle_still_ends_the_map_with_its_message():
    with pytest.raises(WorkerError, match="_Unpicklable: deep inside"):
        with ForkWorkers(_raise_unpicklable, 2) as w:
            list(w.imap([1]))


def test_a_worker_that_dies_ends_the_map_instead_of_waiting_for_it():
    with pytest.raises(WorkerError, match=r"died \(exit code -9\)"):
        with ForkWorkers(_square_slowly, 2) as w:
            it = w.imap(range(1000))
            next(it)
            os.kill(w.pids[1], signal.SIGKILL)
            list(it)


def test_workers_ignore_the_stop_signals_a_process_group_gets():
    with ForkWorkers(_square_slowly, 2) as w:
        it = w.imap(range(40))
        first = [next(it) for _ in range(2)]
        for pid in w.pids:
            os.kill(pid, signal.SIGTERM)
            os.kill(pid, signal.SIGINT)
        assert first + list(it) == [x * x for x in range(40)]


class _Stop(Exception):
    pass


def test_a_stop_signal_while_forking_is_raised_after_and_leaves_no_worker(monkeypatch):
    """The signal reaches the parent once every worker is made (none is half-made), and
    the workers it made are killed, not left to block the exit."""
    started = []
    real_start = workers_mod.mp.get_context("fork").Process.start

    def start(self):
        real_start(self)
        started.append(self.pid)
        if len(started) == 1:
            os.kill(os.getpid(), signal.SIGTERM)  # held until every worker is forked

    def stop(signum, frame):
        raise _Stop

    old = signal.signal(signal.SIGTERM, stop)
    monkeypatch.setattr(type(workers_mod.mp.get_context("fork").Process()), "start", start)
    try:
        with pytest.raises(_Stop):
            ForkWorkers(_square_slowly, 3)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert len(started) == 3
    assert all(_gone(p) for p in started)


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError):
        ForkWorkers(_square_slowly, 0)
