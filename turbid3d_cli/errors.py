"""Error types that the command line maps to one clear line and a non-zero exit."""

import signal


class Turbid3dError(Exception):
    """Base of every expected failure: bad input, bad config, unreadable artifact.

    The message is one line a user can act on: what is wrong, where, what to do.
    """

    exit_code = 2


class ConfigError(Turbid3dError):
    """A YAML config (rig, scene, calibration, capture) has one or more problems.

    All problems found in the file are reported together.
    """

    def __init__(self, path, problems):
        self.path = str(path)
        self.problems = list(problems)
        lines = "; ".join(self.problems)
        super().__init__(f"{self.path}: {len(self.problems)} problem(s): {lines}")

    def __reduce__(self):  # picklable (from a worker process) with its own arguments
        return type(self), (self.path, self.problems)


class InputError(Turbid3dError):
    """An input file or folder is missing, unreadable or inconsistent."""


class ArtifactError(Turbid3dError):
    """An artifact is of the wrong kind, an unknown schema, or incomplete."""


class Terminated(BaseException):
    """SIGTERM or SIGHUP arrived (a job scheduler, `kill`, a closed terminal): raised in the
    main thread, like KeyboardInterrupt for Ctrl-C, so that every output being written is
    cleaned up on the way out (not an Exception: nothing may mistake it for a failed
    capture and go on)."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


# A stop signal raises KeyboardInterrupt or Terminated between bytecodes, wherever the
# main thread is. Inside a library's callback (h5py converting a type, say) the library
# can swallow it and fail with an error of its own ("TypeError: Operation not defined
# for data type class"): the command's handlers note each stop here first, so that such
# an error is still taken for the stop it was (`stop_noted`), not for a bug.
_stop = {"signum": None}


def note_stop(signum: int) -> None:
    """Record that stop signal `signum` arrived (the command's signal handlers)."""
    _stop["signum"] = int(signum)


def clear_stop() -> None:
    _stop["signum"] = None


def stop_noted() -> BaseException | None:
    """The exception of the stop signal noted since `clear_stop` (KeyboardInterrupt for
    SIGINT, Terminated otherwise), or None."""
    signum = _stop["signum"]
    if signum is None:
        return None
    return KeyboardInterrupt() if signum == signal.SIGINT else Terminated(signum)
