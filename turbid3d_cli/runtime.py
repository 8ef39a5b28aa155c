"""Process-wide settings the `turbid3d` command makes before numpy loads, also for the
benchmarks in bench/, so that they measure what the command does. No numpy here."""

from __future__ import annotations

import os


def small_pages_for_numpy():
    """Have numpy (imported after this) not ask Linux for huge pages
    (NUMPY_MADVISE_HUGEPAGE=0, numpy's documented switch; a value the user set is kept).

    numpy advises MADV_HUGEPAGE on every array of 4 MB or more. Under the kernel's default
    `defrag` setting (madvise), a fault in such an array that finds no free 2 MB page
    compacts memory then and there, and once the page cache holds a night's TIFF stacks
    free 2 MB pages are few: on this project's VM, writing a fresh 37 MB array took up to
    0.35-0.59 s instead of 0.007-0.017 s. `process` of a full-resolution capture ran in
    4.9-7.0 s with numpy's default and 3.4-3.6 s without (triangulate 0.9-2.6 s against
    0.6-0.7 s; interleaved, 4 runs each), and the simulator's water kernels took 18.7-21.2
    s against 8.4-11.8 s. What huge pages gain is within a few per cent: the stacks are
    read from the page cache, whose pages numpy does not allocate."""
    os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")
