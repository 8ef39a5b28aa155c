"""The forked workers behind `simulate --jobs`: order, errors, and stopping that cannot hang."""

import os
import signal
import threading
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


def test_an_unfinished_map_is_killed_at_once_and_the_pool_cannot_be_reused():
    w = ForkWorkers(_square_slowly, 2)
    pids = w.pids
    it = w.imap(range(10_000))
    assert [next(it) for _ in range(3)] == [0, 1, 4]
    with pytest.raises(RuntimeError, match="answers due"):  # would read the old answers
        w.imap(range(5))
    t0 = time.monotonic()
    w.kill()
    w.kill()  # again (a second stop signal): nothing left to do
    assert time.monotonic() - t0 < 2.0
    assert all(_gone(p) for p in pids)
    with pytest.raises(RuntimeError, match="ended"):
        w.imap(range(5))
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
    with pytest.raises(WorkerError, match=r"died before it answered \(killed by signal 9"):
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
    """The signal is noted while the workers are forked and raised once every one is
    recorded, then they are killed: none is half-made, none left to block the exit. With
    another thread alive, which a signal mask would let take the signal."""
    started = []
    real_start = workers_mod._start

    def start(*args):
        pid = real_start(*args)
        started.append(pid)
        if len(started) == 1:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)  # time for the other thread to take it, were it masked here
        return pid

    def stop(signum, frame):
        raise _Stop

    idle = threading.Event()
    other = threading.Thread(target=idle.wait, daemon=True)
    other.start()
    old = signal.signal(signal.SIGTERM, stop)
    monkeypatch.setattr(workers_mod, "_start", start)
    try:
        with pytest.raises(_Stop):
            ForkWorkers(_square_slowly, 3)
        assert signal.getsignal(signal.SIGTERM) is stop  # the handler is back
    finally:
        signal.signal(signal.SIGTERM, old)
        idle.set()
    assert len(started) == 3
    assert all(_gone(p) for p in started)


def test_an_ignored_signal_while_forking_stays_ignored(monkeypatch):
    """Under nohup SIGHUP is ignored: one that comes while the workers are forked leaves
    a working pool (it was noted, and the pool killed for it)."""
    real_start = workers_mod._start

    def start(*args):
        os.kill(os.getpid(), signal.SIGHUP)
        return real_start(*args)

    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    monkeypatch.setattr(workers_mod, "_start", start)
    try:
        with ForkWorkers(_square_slowly, 2) as w:
            assert list(w.imap(range(6))) == [x * x for x in range(6)]
        assert signal.getsignal(signal.SIGHUP) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGHUP, old)


def test_two_maps_at_once_are_refused():
    with ForkWorkers(_square_slowly, 2) as w:
        a = w.imap(range(5))
        with pytest.raises(RuntimeError, match="answers due"):
            w.imap(range(100, 105))  # before a's first answer: they would swap answers
        assert list(a) == [x * x for x in range(5)]
        assert list(w.imap(range(3))) == [0, 1, 4]  # once a is done


_SCRIPT = """
import os, sys, time
sys.path.insert(0, {root!r})
from turbid3d_cli.stages.workers import ForkWorkers
w = ForkWorkers(lambda x: x, 2)
print(*w.pids, flush=True)
{end}
"""


@pytest.mark.parametrize("end", ["os._exit(0)", "sys.exit(0)"])
def test_workers_end_when_their_parent_dies_or_exits_without_ending_them(end):
    """A parent SIGKILLed (os._exit: no clean-up at all) leaves no worker for ever: each
    sees its pipe end; one that exits with the pool alive neither hangs nor leaves any."""
    import subprocess
    import sys
    from pathlib import Path

    root = str(Path(__file__).resolve().parents[1])
    res = subprocess.run([sys.executable, "-c", _SCRIPT.format(root=root, end=end)],
                         capture_output=True, text=True, timeout=30)
    assert res.returncode == 0, res.stderr
    pids = [int(p) for p in res.stdout.split()]
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and not all(_gone(p) for p in pids):
        time.sleep(0.05)
    assert all(_gone(p) for p in pids)


def _config_error(x):
    from turbid3d_cli.errors import ConfigError

    raise ConfigError("rig.yaml", ["a: must be a number", "b: unknown key"])


def test_an_exception_with_its_own_arguments_reaches_the_parent_as_itself():
    from turbid3d_cli.errors import ConfigError

    with pytest.raises(ConfigError, match="2 problem"):
        with ForkWorkers(_config_error, 2) as w:
            list(w.imap([1]))


def test_bad_sizes_are_refused():
    with pytest.raises(ValueError):
        ForkWorkers(_square_slowly, 0)
