"""Which rows of a step each learner forward takes, on each rank.

Two plans: ``micro_batch_size`` rows per forward over contiguous row shares
(``tokens`` 0), or rows packed by length up to a budget of padded tokens per
forward (rows x longest row) over shares balanced by tokens. A share stays
contiguous either way: ranks return their rows' log-probs in row order and the
learner group concatenates them rank by rank.

Every rank plans every rank's micro-batches from the same lengths, so all agree
on the count without a message: under ZeRO-3 each forward is collective, and a
rank with fewer micro-batches pads with empty ones (``rows_or_dummy``).
"""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Sequence

from r2dist.workers.distributed import shard


def token_shard(lengths: Sequence[int], rank: int, world: int) -> slice:
    """Rank ``rank``'s contiguous rows whose token sum is nearest ``1 / world`` of the whole."""
    prefix = [0, *itertools.accumulate(lengths)]

    def cut(k: int) -> int:
        """The row boundary whose prefix sum is closest to k / world of the total."""
        if k >= world:
            return len(lengths)
        target = prefix[-1] * k / world
        i = bisect.bisect_left(prefix, target)
        return i - 1 if i > 0 and target - prefix[i - 1] < prefix[i] - target else i

    return slice(cut(rank), max(cut(rank), cut(rank + 1)))


def packed(rows: range, lengths: Sequence[int], budget: int) -> list[list[int]]:
    """``rows`` longest first, each micro-batch filled while rows x its longest row
    stays within ``budget`` (a row longer than the budget goes alone): sorting
    by length keeps the padding small."""
    batches: list[list[int]] = []
    for row in sorted(rows, key=lambda i: -lengths[i]):
        current = batches[-1] if batches else None
        # The first row of a micro-batch is its longest.
        if current and (len(current) + 1) * lengths[current[0]] <= budget:
            current.append(row)
        else:
            batches.append([row])
    return [sorted(b) for b in batches]


def rank_plan(
    lengths: Sequence[int], rank: int, world: int, rows: int, tokens: int
) -> list[list[int]]:
    """Rank ``rank``'s micro-batches (row indices) before padding to the common count."""
    n = len(lengths)
    if tokens > 0:
        return packed(range(n)[token_shard(lengths, rank, world)], lengths, tokens)
    own = range(n)[shard(n, rank, world)]
    return [list(own[i : i + rows]) for i in range(0, len(own), rows)]


def micro_batches(
    lengths: Sequence[int], rank: int, world: int, rows: int, tokens: int = 0
) -> list[list[int]]:
    """This rank's micro-batches as row indices, padded with empty ones to the most any
    rank has. ``lengths``: prompt + response tokens of every row of the step."""
    count = max(len(rank_plan(lengths, r, world, rows, tokens)) for r in range(world))
    own = rank_plan(lengths, rank, world, rows, tokens)
    return own + [[] for _ in range(count - len(own))]
