"""Every message tag of the MPI job, in one table, so that no two kinds of message
can share one.  Two spaces: the world's (rank 0 and the slaves) and a level's
communicator (the slaves that hold one anytime level).

World:        11-16 one each; 8 a slave's answer to a ping between rounds; 6 and 7 a
              scenario batch's results and work (``farm``); 10 and 17-19
              multigrid's set-up; 9 a request to move
              multigrid's cuts, and the word back (``multigrid.replan``); 20 + 3 * level + i the early
              finals of a level (i: m, lev, statistics); 90 + 8 * level a level's
              balance log.
A level's:    0-127 the halo (16 * direction + array, as the sender sees the
              direction); 128 + i the cuts' migration (i: links, m, lev); 200 + i
              multigrid's gather to the coarse rank; 210 its scatter back; 256 +
              16 * level + i the ghost nodes of a relaxed coarse level.
"""
from __future__ import annotations

# the world's
TAG_BLOCK, TAG_HEART, TAG_FINAL, TAG_CMD, TAG_REPLY, TAG_SNAP = 11, 12, 13, 14, 15, 16
TAG_MG_HEAD, TAG_MG_ARRAY, TAG_MG_LEVELS = 17, 18, 19
TAG_MG_PLAN = 10                # multigrid's relaxed coarse levels, a part's plan
TAG_MG_REPLAN = 9               # a level's new cuts, from its first part (multigrid.replan)
TAG_PONG = 8                    # a slave's answer to rank 0's ping between rounds
TAG_FARM_RESULT, TAG_FARM_WORK = 6, 7   # a scenario batch (farm): a goal's rows, the next goal
TAG_EARLY = 20                  # + 3 * level + (0: m, 1: lev, 2: statistics)
TAG_BALANCE = 90                # + 8 * level: a level's balance log, from its first part

# a level's communicator
HALO_ARRAYS = 16                # arrays a halo may carry: tag 16 * direction + array
TAG_MIGRATE = 128               # + array (0: links, 1: m, 2: lev)
TAG_GATHER, TAG_SCATTER = 200, 210
TAG_NODES = 256                 # + 16 * relaxed level + array: multigrid's node halo


def node_tag(level: int, array: int) -> int:
    """The tag of the ghost nodes' ``array`` (0-15) at relaxed coarse ``level``."""
    return TAG_NODES + HALO_ARRAYS * level + array


def halo_tag(direction: int, array: int) -> int:
    """The tag of ``array`` sent towards ``direction`` (0-7, as the sender sees it)."""
    if not 0 <= array < HALO_ARRAYS:
        raise ValueError(f"a halo carries at most {HALO_ARRAYS} arrays")
    return HALO_ARRAYS * direction + array
