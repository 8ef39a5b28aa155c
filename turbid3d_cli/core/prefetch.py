"""A software prefetch for compiled kernels: `prefetch(a, i, j, k)` asks the CPU to bring
the cache line holding ``a[i, j, k]`` (a 3-D array) into all cache levels and returns at
once; it never faults, so an index past the data is harmless but wasted.

The scanner needs it where the hardware prefetchers give up: with the depth gate each
tile is filtered only in its own diagonal window of frames, so a frame's read is a few
short runs of cache lines per page, and each line the ring's entering frame needs would
otherwise arrive from memory while the loop waits (docs/pipeline.md, "Speed and memory").

Numba has no prefetch of its own; this is LLVM's ``llvm.prefetch`` intrinsic (read,
locality 3, data cache), declared through llvmlite, which names it after the pointer
type of the IR it builds: ``llvm.prefetch.p0i8`` for the typed ``i8*`` numba's IR still
uses (LLVM 15 and later read typed-pointer IR as opaque and rename the intrinsic to
``.p0``, its current name), ``.p0`` once llvmlite builds opaque ``ptr``. On a CPU
without a prefetch instruction LLVM drops it. `tests/test_scan_kernel.py` checks that
it is in the compiled code on x86-64.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def prefetch(typingctx, a, i, j, k):
    if not (isinstance(a, types.Array) and a.ndim == 3):
        return None
    sig = types.void(a, i, j, k)

    def codegen(context, builder, signature, args):
        aty = signature.args[0]
        arr = context.make_array(aty)(context, builder, args[0])
        idx = [context.cast(builder, v, t, types.intp)
               for v, t in zip(args[1:], signature.args[1:])]
        ptr = cgutils.get_item_pointer(context, builder, aty, arr, idx, wraparound=False)
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fn = builder.module.declare_intrinsic(
            "llvm.prefetch", [i8p], ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32]))
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return sig, codegen
