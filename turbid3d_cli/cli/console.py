"""The console command's first code: stop signals are noted before anything heavy loads.

Importing the command line (click, then a subcommand's numpy, h5py and numba) takes
~0.05 s before `main` installs its handlers, and a Ctrl-C in that time used to end in
Python's traceback of whatever module was loading. Here a stop signal only notes itself
(`errors.note_stop`); `main` then says the one "stopped by" line and exits with
128 + the signal, before the command has started (so there is nothing to clean up).
"""

import signal

from ..errors import note_stop


def _note_only(signum, frame):
    note_stop(signum)


def run():
    """The `turbid3d` console script."""
    for sig in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)):
        if sig is not None and signal.getsignal(sig) in (signal.SIG_DFL,
                                                         signal.default_int_handler):
            signal.signal(sig, _note_only)
    from .main import main

    main(early_handlers=_note_only)
