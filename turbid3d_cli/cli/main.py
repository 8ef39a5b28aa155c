"""`turbid3d`: the group owns only -v/-q, --version and error reporting."""

from __future__ import annotations

import atexit
import ctypes
import difflib
import errno
import importlib
import logging
import os
import signal
import stat
import sys
import threading
from pathlib import Path

import click

from .. import __version__
from ..errors import Terminated, Turbid3dError, clear_stop, note_stop, stop_noted
from ..runtime import small_pages_for_numpy
from .options import echo_error

#: subcommand name -> module in this package (imported lazily, so --help stays fast)
COMMANDS = {
    "patterns": "patterns",
    "simulate": "simulate",
    "decode-graycode": "decode_graycode",
    "calibrate": "calibrate",
    "scan": "scan",
    "triangulate": "triangulate",
    "crosscheck": "crosscheck",
    "process": "process",
    "evaluate": "evaluate",
}


#: errno -> what to do, for the failures of the machine rather than of turbid3d
_SYSTEM_ERRORS = {
    errno.ENOSPC: "free some space or write the output elsewhere (-o)",
    errno.EDQUOT: "free some space or write the output elsewhere (-o)",
    errno.EACCES: "check the permissions, or write the output elsewhere (-o)",
    errno.EPERM: "check the permissions, or write the output elsewhere (-o)",
    errno.EROFS: "the file system is read-only: write the output elsewhere (-o)",
    errno.EIO: "the disk reported an I/O error: check the drive and copy the data again",
}


class _Group(click.Group):
    """Lazy subcommands; expected failures (bad input, and a subcommand's usage errors: a
    missing file, an option out of range) become one line and exit status 2."""

    def list_commands(self, ctx):
        return list(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        module = importlib.import_module(f"{__package__}.{COMMANDS[name]}")
        return module.command

    def resolve_command(self, ctx, args):
        name = args[0] if args else ""
        if name and not name.startswith("-") and name not in COMMANDS:
            close = difflib.get_close_matches(name, list(COMMANDS), n=1, cutoff=0.6)
            if close:  # `turbid3d proces`: say which command was meant
                raise click.UsageError(f"No such command '{name}'. Did you mean "
                                       f"'{close[0]}'?", ctx)
        return super().resolve_command(ctx, args)

    def parse_args(self, ctx, args):
        given = list(args)  # the parser consumes `args`
        try:
            return super().parse_args(ctx, args)
        except click.UsageError as exc:  # the group's own options (`turbid3d --bogus`)
            if type(exc).__name__ == "NoArgsIsHelpError":  # `turbid3d` alone (click >= 8.2)
                click.echo(ctx.get_help(), color=ctx.color)  # on stdout, for `| less`
                ctx.exit(0)
            if _verbose(given):
                raise
            raise _Failure(_usage_line(exc, ctx.command_path), exc.exit_code) from None

    def invoke(self, ctx):
        try:
            done = super().invoke(ctx)
        except Turbid3dError as exc:
            _raise_if_stopped(exc, ctx)
            if ctx.obj and ctx.obj.get("verbose"):
                raise
            raise _Failure(str(exc), exc.exit_code) from None
        except click.UsageError as exc:  # a missing or bad argument: one line, with the way on
            if ctx.params.get("verbose"):  # (ctx.obj is not set before a subcommand is found)
                raise
            where = (exc.ctx.command_path if exc.ctx is not None
                     else " ".join(filter(None, (ctx.command_path, ctx.invoked_subcommand))))
            raise _Failure(_usage_line(exc, where), exc.exit_code) from None
        except (click.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise
        except (KeyboardInterrupt, Terminated) as exc:  # outputs cleaned up on the way here
            raise _stopped(exc, command=ctx.invoked_subcommand) from None
        except BrokenPipeError:  # `turbid3d ... | head`: the reader left; not an error of ours
            sys.stdout = open(os.devnull, "w")
            raise click.exceptions.Exit(141) from None
        except OSError as exc:  # the disk or the file system said no: not a bug of ours
            _raise_if_stopped(exc, ctx)
            if ctx.obj and ctx.obj.get("verbose"):
                raise
            not_folder = _not_a_folder(exc)
            if not_folder:
                raise _Failure(not_folder, 2) from None
            hint = _SYSTEM_ERRORS.get(exc.errno, "check the path and the free space, or write "
                                                 "the output elsewhere (-o)")
            where = f"{exc.filename}: " if exc.filename else ""
            raise _Failure(f"{where}{exc.strerror or exc}; {hint}", 2) from None
        except Exception as exc:  # a bug: say so in one line unless -v asks for more
            _raise_if_stopped(exc, ctx)
            if ctx.obj and ctx.obj.get("verbose"):
                raise
            raise _Failure(f"internal error: {type(exc).__name__}: {exc} (rerun with -v for "
                           f"the traceback, and please report it)", 1) from None
        # a stop that a library swallowed while the command still finished: its outputs
        # are complete, but whoever sent the signal is told it arrived (128 + the signal)
        _raise_if_stopped(None, ctx)
        return done


def _not_a_folder(exc) -> str | None:
    """The one line for an output folder that is a file, a device, a pipe or a socket
    (`-o /dev/null` to a command that writes a folder; mkdir says only "File exists"),
    or None where that is not what the error is."""
    if exc.errno not in (errno.EEXIST, errno.ENOTDIR) or not exc.filename:
        return None
    path = Path(os.fsdecode(exc.filename))
    for p in (path, *path.parents):  # the deepest one that is there and is no folder
        try:
            mode = os.stat(p).st_mode
        except OSError:
            continue
        if stat.S_ISDIR(mode):
            return None
        kind = "a file" if stat.S_ISREG(mode) else "a device, pipe or socket"
        return (f"{p}: is {kind}, not a folder, and the output needs a folder there; check "
                f"the output path (-o)")
    return None


def _stopped(exc, surfaced=None, *, finished=False, command=None):
    """The one line of a command stopped by a signal (`exc`: KeyboardInterrupt or
    Terminated); `surfaced`: the error the stop came out as, said under -v; `finished`:
    the command finished all the same (a library swallowed the stop); `command`: the
    subcommand stopped (process is rerun with --resume, the others as they were)."""
    signum = getattr(exc, "signum", signal.SIGINT)
    name = signal.Signals(signum).name + (" (Ctrl-C)" if signum == signal.SIGINT else "")
    if finished:
        return _Failure(f"{name} arrived, but the command had finished: its outputs are "
                        f"complete", 128 + signum)
    how = (f" (it surfaced as {type(surfaced).__name__}: {surfaced})"
           if surfaced is not None else "")
    rerun = ("rerun it with --resume to skip the captures already done" if command == "process"
             else "rerun it" if command else "rerun it, or `process --resume` for a batch")
    return _Failure(f"stopped by {name}: nothing it had not finished writing is left "
                    f"(outputs finished before stay; {rerun}){how}", 128 + signum)


def _raise_if_stopped(exc, ctx):
    """A stop signal that a library swallowed and turned into an error of its own (`exc`)
    is still the stop (`errors.stop_noted`): one line, exit status 128 + the signal. With
    `exc` None the command finished despite the stop, and says so."""
    stop = stop_noted()
    if stop is not None:
        verbose = bool(ctx.obj and ctx.obj.get("verbose"))
        raise _stopped(stop, exc if verbose else None, finished=exc is None,
                       command=ctx.invoked_subcommand) from None


def _verbose(args) -> bool:
    """-v among the group's own options (alone or in a cluster, -qv), before the
    subcommand's name."""
    for a in args:
        if a == "--" or not a.startswith("-"):
            return False
        if a == "--verbose" or (a[1:2] != "-" and "v" in a[1:]):
            return True
    return False


#: the options of turbid3d itself, which go before the command
GROUP_OPTIONS = ("-q", "--quiet", "-v", "--verbose")


def _usage_line(exc, where):
    """A usage error as one line that says where the help is."""
    body, see = exc.format_message().rstrip("."), f"'{where} --help'"
    if isinstance(exc, click.NoSuchOption) and exc.option_name in GROUP_OPTIONS:
        command = where.split()[-1] if " " in where else "COMMAND"
        return (f"{exc.option_name} is an option of turbid3d itself, not of {command}: put "
                f"it before the command (turbid3d {exc.option_name} {command} ...)")
    return f"{body} See {see}." if body.endswith(("?", "?)")) else f"{body}; see {see}"


class _Failure(click.ClickException):
    def __init__(self, message, code):
        super().__init__(message)
        self.exit_code = code

    def show(self, file=None):
        echo_error(" ".join(self.format_message().split()))  # one line, whatever it quotes


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="turbid3d")
@click.option("-v", "--verbose", is_flag=True, help="More detail on stderr; tracebacks on error.")
@click.option("-q", "--quiet", is_flag=True, help="No progress bars or notes on stderr.")
@click.pass_context
def cli(ctx, verbose, quiet):
    """turbid3d: structured-light 3D you can trust in turbid water.

    Two cameras mirrored about a central projector; every 3D point is checked
    across the cameras and given a trust class. Each subcommand reads and writes
    files (TIFF stacks, HDF5, PLY, YAML), so any stage can be rerun on its own.
    """
    ctx.ensure_object(dict)
    ctx.obj["verbose"] = verbose
    ctx.obj["quiet"] = quiet
    logging.basicConfig(level=logging.DEBUG if verbose else logging.WARNING,
                        stream=sys.stderr, format="%(levelname)s %(name)s: %(message)s")
    # tifffile logs what it finds wrong in a damaged file (several lines per page) before
    # the reader turns it into one error line of ours; its detail is for -v
    logging.getLogger("tifffile").setLevel(logging.DEBUG if verbose else logging.CRITICAL)


def main(early_handlers=None):
    """The console command (`turbid3d`; from Python, call `cli`). `early_handlers`: the
    handler `console.run` installed for the stop signals while this module loaded (it
    notes them; a stop noted then ends the command here, before it starts). Once the command is
    done, the process ends with `os._exit` after the exit handlers ran and the output is
    flushed: the interpreter's teardown of numba's runtime and of every module costs
    ~0.17 s a command (5 % of a full-resolution `process`), and every file of ours is
    closed by then. Not under a profiler or tracer, nor while another thread of the
    program still runs: those end the ordinary way."""
    _keep_freed_memory()
    small_pages_for_numpy()  # before a subcommand imports numpy
    try:
        _stop_cleanly_on_termination(early_handlers)
        stop = stop_noted()  # during the imports
        if stop is not None:
            raise stop
        cli(prog_name="turbid3d")  # standalone: always ends in SystemExit
        code = 0
    except (KeyboardInterrupt, Terminated) as exc:  # before the command started
        failure = _stopped(exc)
        failure.show()
        code = failure.exit_code
    except SystemExit as exc:
        code = exc.code
    if code is None:
        code = 0
    elif not isinstance(code, int):  # what sys.exit("message") does
        print(code, file=sys.stderr)
        code = 1
    if sys.gettrace() or sys.getprofile() or any(
            t.is_alive() and not t.daemon for t in threading.enumerate()
            if t is not threading.main_thread()):
        sys.exit(code)
    _exit_now(code)


def _stop_cleanly_on_termination(early_handlers=None):
    """SIGTERM and SIGHUP raise `Terminated` in the main thread, so that a stage stopped
    by a job scheduler, `kill` or a closed terminal removes its temporary files and the
    folders it made, as Ctrl-C does, and exits with 128 + the signal's number. A signal
    the caller set to be ignored (`nohup`) stays ignored. (Python runs the handler
    between bytecodes: after the compiled kernel that is running, a second at most.)
    `early_handlers` (`console.run`'s) are replaced too, and the stop they noted is kept;
    without them any stop noted before is cleared (an earlier call in this process)."""
    if early_handlers is None:
        clear_stop()
    ours = (early_handlers,) if early_handlers is not None else ()
    for sig in (getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)):
        if sig is not None and signal.getsignal(sig) in (signal.SIG_DFL, *ours):
            signal.signal(sig, _raise_terminated)
    if signal.getsignal(signal.SIGINT) in (signal.default_int_handler, *ours):
        signal.signal(signal.SIGINT, _raise_interrupt)


def _raise_terminated(signum, frame):
    note_stop(signum)
    raise Terminated(signum)


def _raise_interrupt(signum, frame):
    """Ctrl-C: Python's KeyboardInterrupt, noted first (`errors.note_stop`)."""
    note_stop(signum)
    raise KeyboardInterrupt


def _keep_freed_memory():
    """Ask glibc's malloc to keep freed memory for reuse rather than give every large
    array's pages back to the kernel at once (arrays up to 32 MB, the most it allows, come
    from the heap; its top is trimmed above 1 GB). The stages allocate and free many
    12-37 MB per-pixel arrays, and a page given back costs a fault to get again, ~3-5 us
    on a VM that reports free pages to its host (0.5 us otherwise). Elsewhere a no-op."""
    try:
        libc = ctypes.CDLL("libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # not glibc (macOS, musl, Windows)
        return
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt(_M_MMAP_THRESHOLD, 32 << 20)
    mallopt(_M_TRIM_THRESHOLD, 1 << 30)


_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # glibc's <malloc.h>


def _exit_now(code):
    atexit._run_exitfuncs()  # logging.shutdown, and coverage or whatever else registered
    try:
        sys.stdout.flush()
    except BrokenPipeError:  # `| head`: the reader left, as the group reports it
        code = code or 141
    except (OSError, ValueError) as exc:  # a full disk under a redirection, say
        print(f"turbid3d: error: writing the output: {exc}", file=sys.stderr)
        code = code or 120
    try:
        sys.stderr.flush()
    except (OSError, ValueError):
        pass
    os._exit(code)


if __name__ == "__main__":
    main()
