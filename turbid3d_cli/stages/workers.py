"""Forked worker processes that map a function over tasks in order, and stop at once.

`multiprocessing.Pool` shares one task queue between its workers, guarded by a lock.
A worker killed while it waits for a task can die holding that lock, and
`Pool.terminate()` then waits for it for ever: `simulate` hung about one run in ten when
its process group was sent SIGTERM. Here every worker has a pipe of its own, so nothing
is shared that a killed worker could leave locked:

- task i goes to worker i mod N, which answers its tasks in the order it got them, so
  the parent reads the answers in task order from the pipes in turn;
- at most `depth` tasks are out per worker, so memory is bounded by N * depth answers;
  tasks must be small (a frame's index, not its pixels): the parent sends the next one
  while the worker may be sending an answer;
- the workers ignore Ctrl-C, SIGTERM and SIGHUP (which a terminal, systemd or docker
  send to the whole process group): the parent alone decides, and on a stop it SIGKILLs
  them, which cannot hang;
- the workers are plain `os.fork` children, each pid recorded as fork returns it: while
  they are forked, the parent's stop handlers are swapped for one that only notes the
  signal, which is raised once every worker is recorded (a signal mask would not do: in
  a process with other threads one of them takes the signal, and its Python handler
  runs in the main thread anyway). multiprocessing does not know them, so its exit
  hook (which would SIGTERM them, in vain, and wait) never waits for them;
- a worker holds only its own end of its own pipe, so it sees the parent's death as the
  end of its pipe and exits;
- `fn` must not run numba's parallel kernels once the parent has (its GNU OpenMP layer
  SIGTERMs a forked child that does, which the workers ignore); `simulate`'s renderer
  runs none;
- an exception in a worker is raised in the parent, with the worker's traceback as its
  cause (`WorkerError` if it does not survive pickling); a worker that dies (the kernel's
  OOM killer) ends the map with `WorkerError`, where a Pool would wait for it for ever.
"""

from __future__ import annotations

import collections
import os
import pickle
import signal
import sys
import threading
import traceback
import weakref
from multiprocessing.connection import Pipe
from typing import Callable, Iterable, Iterator

from ..errors import Turbid3dError

STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                     if hasattr(signal, n))


class WorkerError(Turbid3dError):
    """A worker died before it answered, or raised what cannot be passed on."""

    exit_code = 1


class RemoteTraceback(Exception):
    """The traceback of an exception raised in a worker, as its cause in the parent."""

    def __str__(self):
        return self.args[0]


def _serve(fn, conn):
    """A worker's life; never returns into the parent's code (`_start` exits)."""
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):  # the parent is gone
            return
        if task is None:
            return
        try:
            answer = (True, fn(task))
        except BaseException as exc:  # noqa: BLE001 - handed to the parent, which raises it
            answer = (False, (_passable(exc), traceback.format_exc()))
        try:
            conn.send(answer)
        except (BrokenPipeError, ConnectionError):  # the parent is gone
            return
        except Exception:  # noqa: BLE001 - an answer that does not pickle
            conn.send((False, (None, traceback.format_exc())))


def _passable(exc):
    """`exc` if it survives the trip to the parent, else None (an __init__ that takes
    other arguments than its args fails only when the parent unpickles it)."""
    try:
        pickle.loads(pickle.dumps(exc))
    except Exception:  # noqa: BLE001
        return None
    return exc


def _start(fn, ours, theirs, others, mask):
    """Fork one worker; in the child, serve and exit, whatever happens. The stop signals
    are blocked in the forking thread: the child ignores them before it takes any."""
    pid = os.fork()
    if pid:
        return pid
    code = 1
    try:
        for sig in STOP_SIGNALS:
            signal.signal(sig, signal.SIG_IGN)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)  # one held meanwhile: dropped
        for c in (ours, *others):  # only its own end of its own pipe stays open
            c.close()
        _serve(fn, theirs)
        code = 0
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001 - exiting anyway
                pass
        os._exit(code)


def _kill(pids, conns):
    """SIGKILL and reap the workers left in `pids`; safe to run again if interrupted."""
    for pid in list(pids):
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    _reap(pids)
    while conns:
        conns.pop().close()


def _reap(pids, status=None):
    while pids:
        pid = pids[-1]
        try:
            _, st = os.waitpid(pid, 0)
        except ChildProcessError:  # reaped already
            st = None
        if status is not None and st is not None:
            status[pid] = os.waitstatus_to_exitcode(st)
        pids.pop()


class ForkWorkers:
    """`jobs` forked processes that run `fn` (inherited by fork, not pickled).

    Use as a context manager, or end it with `close()` (let the workers finish) or
    `kill()` (stop them now; what an exception, a stop signal included, should do)."""

    def __init__(self, fn: Callable, jobs: int, depth: int = 2):
        if jobs < 1 or depth < 1:
            raise ValueError("jobs and depth must be >= 1")
        self.depth = depth
        self._pids: list[int] = []
        self._conns: list = []
        self._out = collections.deque()  # the worker of each task sent, not yet answered
        self._ended = False
        self._busy = False  # a map is under way (from imap() on, not its first answer)
        # also when the pool is dropped unended, or at the interpreter's exit
        self._finalizer = weakref.finalize(self, _kill, self._pids, self._conns)
        for stream in (sys.stdout, sys.stderr):  # or a child may write it out again
            stream.flush()
        noted = []
        swapped = {}
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, [])  # the current one, unchanged
        try:
            if threading.current_thread() is threading.main_thread():
                for sig in STOP_SIGNALS:  # ignored ones (nohup's SIGHUP), C handlers: kept
                    handler = signal.getsignal(sig)
                    if handler not in (signal.SIG_IGN, None):
                        swapped[sig] = handler  # first: restored even if cut off here
                        signal.signal(sig, lambda signum, frame: noted.append(signum))
            signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
            for _ in range(jobs):
                ours, theirs = Pipe(duplex=True)
                self._conns.append(ours)
                try:
                    self._pids.append(_start(fn, ours, theirs, self._conns[:-1], mask))
                finally:
                    theirs.close()
        except BaseException:
            self.kill()
            raise
        finally:
            self._restore(swapped, mask)
        if noted:  # a stop while forking: as if it came now
            self.kill()
            signal.raise_signal(noted[0])

    def _restore(self, handlers, mask):
        """The stop handlers back, then the signal mask (a stop held by it is raised by
        its own handler then); a stop raised on the way is raised once all are back,
        after the workers are killed."""
        stop = None
        for sig, handler in handlers.items():
            while True:
                try:
                    signal.signal(sig, handler)
                    break
                except BaseException as exc:  # noqa: BLE001 - raised below
                    stop = stop or exc
        try:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        except BaseException as exc:  # noqa: BLE001 - raised below
            stop = stop or exc
        if stop is not None:
            self.kill()
            raise stop

    @property
    def pids(self) -> list[int]:
        return list(self._pids)

    def imap(self, tasks: Iterable) -> Iterator:
        """fn(task) for each task, in order, `depth` tasks ahead per worker."""
        if self._ended or self._busy or self._out:
            raise RuntimeError("this pool has ended, or a map left unfinished still has "
                               "answers due: start another")
        self._busy = True
        return self._imap(iter(tasks))

    def _imap(self, tasks):
        try:
            yield from self._answers(tasks)
        finally:
            self._busy = False

    def _answers(self, tasks):
        n = len(self._conns)
        out = self._out

        def send(w):
            for task in tasks:
                try:
                    self._conns[w].send(task)
                except OSError:  # the worker died: its recv below says so
                    pass
                out.append(w)
                return

        for i in range(n * self.depth):
            send(i % n)
        while out:
            w = out[0]
            try:
                ok, value = self._conns[w].recv()
            except (EOFError, OSError):  # its pipe ended: it is gone, or on its way out
                pid = self._pids[w]
                status = {}
                _reap([pid], status)
                self._pids.remove(pid)
                self.kill()
                code = status.get(pid)
                how = (f"killed by signal {-code}" if code is not None and code < 0
                       else f"exit code {code}")
                raise WorkerError(f"a worker (pid {pid}) died before it answered ({how}; "
                                  f"SIGKILL from the system is most often memory running "
                                  f"out: try fewer --jobs)") from None
            except Exception as exc:  # noqa: BLE001 - an answer that does not unpickle
                self.kill()
                raise WorkerError(f"a worker's answer could not be read: {exc}") from exc
            out.popleft()
            if not ok:  # the worker's exception, as the same function in-process would
                exc, tb = value
                self.kill()
                if exc is None:
                    exc = WorkerError(f"a worker failed: {tb.strip().splitlines()[-1]}")
                raise exc from RemoteTraceback(tb)
            send(w)
            yield value

    def close(self) -> None:
        """Let the workers finish, and reap them; kill them if answers are still due
        (a map left unfinished), as a worker blocked on its answer would never end."""
        if self._out:
            self.kill()
            return
        for c in self._conns:
            try:
                c.send(None)
            except OSError:
                pass
        _reap(self._pids)
        self.kill()  # closes the pipes

    def kill(self) -> None:
        """SIGKILL the workers and reap them; returns at once, and may be called again
        (a second stop signal while it runs)."""
        self._ended = True
        self._out.clear()
        _kill(self._pids, self._conns)
        if not self._pids:
            self._finalizer.detach()

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if kind is None:
            self.close()
        else:
            self.kill()
