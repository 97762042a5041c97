"""A cycle counter readable inside compiled code, for the engine's time per phase.

:func:`cycles` reads the processor's time-stamp counter (LLVM's ``llvm.readcyclecounter``:
``rdtsc`` on x86-64), a few nanoseconds a read and no effect on any arithmetic, so the engine
can time its phases (contacts, walls, neighbour rebuilds, body update) inside its compiled
loop on every run.  The counter ticks at a constant rate on current x86-64 processors
(``constant_tsc``); the engine converts ticks to seconds with the ratio of the wall-clock time
of its compiled calls to their ticks, measured in the same run.  On a processor without such a
counter LLVM returns 0 and the phase times are reported as unknown.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.core.extending import intrinsic

__all__ = ["cycles", "TM_PAIRS", "TM_WALLS", "TM_WALLS_UPDATE", "TM_REBUILD", "TM_REBALANCE", "TM_FORCES",
           "TM_REACTIONS", "TM_BODIES", "TM_ADVANCE", "TM_NEAR", "TM_COLUMNS", "PHASE_NAMES"]

# columns of the engine's timer array ``TM`` (uint64, one row per work chunk and a last row for
# the whole step): rows 0..n-1 hold each chunk's contact passes, the last row the step's phases
TM_PAIRS = 0          # sphere-sphere contacts of the chunk's body-pair segments (straw-straw, inside a straw excluded)
TM_WALLS = 1          # sphere-wall and sphere-mesh contacts of the chunk's bodies (tube, disc, plates)
TM_WALLS_UPDATE = 2   # moving walls and meshes to their pose of the step
TM_REBUILD = 3        # neighbour-list rebuilds (grid, pairs, wall candidates, history transfer)
TM_REBALANCE = 4      # re-cutting the pair chunks between rebuilds
TM_FORCES = 5         # the whole contact launch (the chunks' passes plus the parallel launch)
TM_REACTIONS = 6      # summing the wall reactions of the chunks
TM_BODIES = 7         # the body update: forces and torques gathered, kicks, drifts, sphere positions
TM_ADVANCE = 8        # everything inside the compiled step loop
TM_NEAR = 9           # refreshing the list of listed pairs near enough to touch (neighbours.fill_near)
TM_COLUMNS = 10
PHASE_NAMES = {TM_PAIRS: "sphere_sphere", TM_WALLS: "sphere_wall", TM_WALLS_UPDATE: "wall_motion",
               TM_REBUILD: "neighbour_rebuild", TM_REBALANCE: "chunk_rebalance", TM_REACTIONS: "wall_reactions",
               TM_BODIES: "body_update", TM_NEAR: "near_pairs"}


@intrinsic
def cycles(typingctx):
    """The cycle counter (uint64) inside an ``@njit`` function."""
    sig = types.uint64()

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.IntType(64), [])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.readcyclecounter")
        return builder.call(fn, [])

    return sig, codegen
