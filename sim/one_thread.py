"""Whether a compiled loop should run as a plain loop: one numba thread (sim.engine.threads_for gives small scenes
one; a dask worker of the chart runs with one).

Contract. `one_thread()` is callable from `@njit` code: True when numba runs one thread now. The parallel kernels
of a step test it and then run their loop with `range` instead of `prange`, over the same body (an inlined
function, so the two loops cannot drift apart): numba's parallel launch costs 2-5 us a loop however little the loop
does (measured here: 2.1 us with one thread, 4-5 with two, for nine elements), which made a step of a 9-particle
scene 18 us where its arithmetic takes well under one. Not the neighbour list's two passes (sim.neighbors
.half_list_forces, sim.fast_path.kick_collide_drift): a second loop doubled their compile, 21 and 14 s of a first
start's 156, for scenes of 16 to 195 particles only (below 16 the brute-force path runs). With one thread the
plain loop does the same arithmetic in the same order, so the results are the same bits. A kernel with
reductions writes them out in both loops: numba recognises a parallel reduction only as a statement of the prange
loop's own body.

Why an intrinsic: `numba.get_num_threads()` compiled into a function reads the threading layer through a ctypes
pointer, which numba cannot cache (every kernel that used it compiled afresh in every process). The threading
layer's `get_num_threads` is also an LLVM symbol, the one numba's own parallel loops call by name; calling it by
name caches like any other code. The symbol exists once numba has started its threads: done on import here, before
any kernel that uses it is compiled or loaded.
"""

from __future__ import annotations

import numba
from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

numba.get_num_threads()  # starts numba's threading layer, which registers its symbols (see above)


@intrinsic
def _threads(typingctx):
    def codegen(context, builder, signature, args):
        fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(cgutils.intp_t, []), "get_num_threads")
        return builder.call(fn, [])
    return types.intp(), codegen


@njit(cache=True, inline="always")
def one_thread():
    return _threads() == 1
