"""Forked worker processes that map a function over tasks in order, and stop at once.

`multiprocessing.Pool` shares one task queue between its workers, guarded by a lock.
A worker killed while it waits for a task can die holding that lock, and
`Pool.terminate()` then waits for it for ever: `simulate` hung about one run in ten when
its process group was sent SIGTERM. Here every worker has a pipe of its own, so nothing
is shared that a killed worker could leave locked:

- task i goes to worker i mod N, which answers its tasks in the order it got them, so
  the parent reads the answers in task order from the pipes in turn;
- at most `depth` tasks are out per worker, so memory is bounded by N * depth answers;
- the workers ignore Ctrl-C, SIGTERM and SIGHUP (which a terminal, systemd or docker
  send to the whole process group): the parent alone decides, and on a stop it SIGKILLs
  them, which cannot hang;
- those signals are held while the workers are forked, so that none reaches a half-made
  worker; one that came meanwhile is raised in the parent once all are made, and the
  workers are then killed;
- an exception in a worker is raised in the parent, with the worker's traceback as its
  cause; a worker that dies (the kernel's OOM killer) ends the map with `WorkerError`,
  where a Pool would wait for its answer for ever.
"""

from __future__ import annotations

import collections
import multiprocessing as mp
import signal
import traceback
import weakref
from typing import Callable, Iterable, Iterator

STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP")
                     if hasattr(signal, n))


def _kill(procs, conns):
    for p in procs:
        if p.is_alive():
            p.kill()
    for p in procs:
        p.join()
    for c in conns:
        c.close()
    for p in procs:
        p.close()
    procs.clear()
    conns.clear()


class WorkerError(RuntimeError):
    """A worker raised, or died, before it answered."""


def _serve(fn, conn, inherited):
    for c in inherited:  # the parent's ends of the pipes to the workers forked before
        c.close()
    for sig in STOP_SIGNALS:  # a pending stop signal is discarded here, unhandled
        signal.signal(sig, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
    while True:
        try:
            task = conn.recv()
        except EOFError:  # the parent is gone
            return
        if task is None:
            return
        try:
            conn.send((True, fn(task)))
        except BaseException as exc:  # noqa: BLE001 - handed to the parent, which raises it
            tb = traceback.format_exc()
            try:
                conn.send((False, (exc, tb)))
            except Exception:  # noqa: BLE001 - an exception that does not pickle
                conn.send((False, (None, tb)))


class RemoteTraceback(Exception):
    """The traceback of an exception raised in a worker, as its cause in the parent."""

    def __str__(self):
        return self.args[0]


class ForkWorkers:
    """`jobs` forked processes that run `fn` (inherited by fork, not pickled).

    Use as a context manager: leaving it normally lets the workers finish; leaving it by
    an exception (a stop signal included) kills them."""

    def __init__(self, fn: Callable, jobs: int, depth: int = 2):
        if jobs < 1 or depth < 1:
            raise ValueError("jobs and depth must be >= 1")
        self.depth = depth
        self._procs: list = []
        self._conns: list = []
        self._out = collections.deque()  # the worker of each task sent, not yet answered
        # also when the pool is dropped unended, or at exit: a worker left alive would
        # ignore multiprocessing's SIGTERM at exit, and the exit would wait for it
        self._end = weakref.finalize(self, _kill, self._procs, self._conns)
        ctx = mp.get_context("fork")
        held = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            for _ in range(jobs):
                ours, theirs = ctx.Pipe(duplex=True)
                proc = ctx.Process(target=_serve, args=(fn, theirs, list(self._conns)),
                                   daemon=True, name="turbid3d-worker")
                proc.start()
                theirs.close()
                self._procs.append(proc)
                self._conns.append(ours)
        except BaseException:
            self.kill()
            signal.pthread_sigmask(signal.SIG_SETMASK, held)
            raise
        try:
            signal.pthread_sigmask(signal.SIG_SETMASK, held)  # a held signal raises here
        except BaseException:
            self.kill()
            raise

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._procs]

    def imap(self, tasks: Iterable) -> Iterator:
        """fn(task) for each task, in order, `depth` tasks ahead per worker."""
        tasks = iter(tasks)
        n = len(self._conns)
        out = self._out
        out.clear()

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
            w = out.popleft()
            try:
                ok, value = self._conns[w].recv()
            except (EOFError, ConnectionError, OSError):
                proc = self._procs[w]
                proc.join(1.0)
                raise WorkerError(f"worker {proc.pid} died (exit code {proc.exitcode}) "
                                  f"before it answered") from None
            if not ok:  # the worker's exception, as the same function in-process would
                exc, tb = value
                if exc is None:
                    exc = WorkerError(f"worker {self._procs[w].pid} failed: "
                                      f"{tb.strip().splitlines()[-1]}")
                raise exc from RemoteTraceback(tb)
            send(w)
            yield value

    def close(self) -> None:
        """Let the workers finish, and reap them; kill them if answers are still due
        (a map left unfinished), as a worker blocked on its answer would never end."""
        if not self._out:
            for c in self._conns:
                try:
                    c.send(None)
                except OSError:
                    pass
            for p in self._procs:
                p.join()
        self._end()

    def kill(self) -> None:
        """SIGKILL the workers and reap them; returns at once."""
        self._end()

    def __enter__(self):
        return self

    def __exit__(self, kind, exc, tb):
        if kind is None:
            self.close()
        else:
            self.kill()
