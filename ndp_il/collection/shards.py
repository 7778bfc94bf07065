"""Shards of a collection: ``collect --shard I/N`` gives machine ``I`` of ``N`` its own seeds.

Notation: a collection of ``E`` episodes from base seed ``S``; shard ``I`` of ``N``
(``0 <= I < N``) holds the episodes ``e`` with ``floor(I E / N) <= e < floor((I + 1) E / N)``,
``E_I`` of them; ``f`` is the attempt budget per episode: 1 without ``--only-success`` (every
attempt is kept, so ``E_I`` attempts are made), :data:`ATTEMPTS_PER_EPISODE` (20) with it
(the limit at which any collection gives up).

The seed rule. Shard ``I`` owns the seed block

    ``[S + f floor(I E / N), S + f floor((I + 1) E / N))``

and its attempt ``a`` resets with seed ``S + f floor(I E / N) + a``; it gives up after
``f E_I`` attempts, at the end of its block. Decisions:

- **Contiguous blocks, not interleaved seeds** (``S + I + N a``): LeRobot's
  ``aggregate_datasets`` concatenates whole datasets and cannot interleave their episodes,
  so only blocks give a merge in seed order (shards passed in the order of their first seed).
- **Blocks sized by the attempt budget**: with ``--only-success`` a shard makes more attempts
  than it keeps; a block of ``20 E_I`` seeds leaves room for every attempt it may make, so the
  blocks stay disjoint however many attempts fail, and ``--resume`` continues inside its block.
  Without ``--only-success`` ``f = 1``: the blocks tile ``[S, S + E)`` and the merge of the
  ``N`` shards is the dataset one machine collects with ``--episodes E --seed S``.
- ``--episodes`` is the total ``E`` of the whole collection, so every machine runs the same
  command line but for ``I``.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from ndp_il.core.errors import NdpError, OptionError, param
from ndp_il.core.seeding import MAX_SEED

ATTEMPTS_PER_EPISODE = 20
"""Attempts a collection with ``--only-success`` may make per episode it keeps."""

_SHARD = re.compile(r"^\s*(\d+)\s*/\s*(\d+)\s*$")


@dataclass(frozen=True)
class Shard:
    """Shard ``index`` of ``count`` (``0 <= index < count``)."""

    index: int
    count: int

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"


def parse_shard(text: str | Shard) -> Shard:
    """``"I/N"`` -> :class:`Shard`; a bad value is one line.

    Raises:
        NdpError: Not two integers ``I/N`` with ``N >= 1`` and ``0 <= I < N``.
    """
    if isinstance(text, Shard):
        text = str(text)
    found = _SHARD.match(str(text))
    if not found:
        raise OptionError(f"{param('shard')} must be I/N (shard I of N, counted from 0, e.g. "
                          f"0/4), got "
                       f"{text!r}")
    index, count = int(found.group(1)), int(found.group(2))
    if count < 1:
        raise OptionError(f"{param('shard')} {text}: the number of shards must be at least 1")
    if index >= count:
        raise OptionError(f"{param('shard')} {text}: the shard index must be below {count} (0 to "
                       f"{count - 1})")
    return Shard(index, count)


@dataclass(frozen=True)
class ShardPlan:
    """What one shard collects (see the module doc for the rule).

    Attributes:
        shard: The shard.
        total_episodes: ``E``, the episodes of the whole collection.
        base_seed: ``S``.
        attempts_per_episode: ``f``.
        first_episode: ``floor(I E / N)``.
        episodes: ``E_I``.
        first_seed: The seed of the shard's attempt 0.
        end_seed: One past the last seed of its block.
    """

    shard: Shard
    total_episodes: int
    base_seed: int
    attempts_per_episode: int
    first_episode: int
    episodes: int
    first_seed: int
    end_seed: int

    @property
    def max_attempts(self) -> int:
        """Attempts the shard may make: its block's length."""
        return self.end_seed - self.first_seed

    def record(self) -> dict:
        """The shard as ``meta/ndp_il.json`` records it."""
        return {"index": self.shard.index, "count": self.shard.count,
                "total_episodes": self.total_episodes, "base_seed": self.base_seed,
                "attempts_per_episode": self.attempts_per_episode,
                "first_episode": self.first_episode, "episodes": self.episodes,
                "first_seed": self.first_seed, "end_seed": self.end_seed}


def plan_shard(shard: Shard, total_episodes: int, base_seed: int,
               only_success: bool) -> ShardPlan:
    """The seed block and episode count of ``shard`` of a collection of ``total_episodes``.

    Raises:
        NdpError: Fewer episodes than shards (a shard would be empty), or a block that runs
            past the largest seed.
    """
    if total_episodes < shard.count:
        raise OptionError(f"{param('shard')} {shard} needs {param('episodes')} of at least "
                          f"{shard.count} (the "
                       f"total over all shards; each shard holds at least one), got "
                       f"{total_episodes}")
    per = ATTEMPTS_PER_EPISODE if only_success else 1
    first = total_episodes * shard.index // shard.count
    end = total_episodes * (shard.index + 1) // shard.count
    plan = ShardPlan(shard, total_episodes, base_seed, per, first, end - first,
                     base_seed + per * first, base_seed + per * end)
    if plan.end_seed - 1 > MAX_SEED:
        raise OptionError(f"{param('shard')} {shard} of {param('episodes')} {total_episodes} "
                          f"from {param('seed')} "
                       f"{base_seed} needs seeds up to {plan.end_seed - 1}, beyond {MAX_SEED}")
    return plan


def recorded_plan(record: dict) -> ShardPlan:
    """The :class:`ShardPlan` of a ``meta/ndp_il.json`` shard record."""
    try:
        return ShardPlan(Shard(int(record["index"]), int(record["count"])),
                         int(record["total_episodes"]), int(record["base_seed"]),
                         int(record["attempts_per_episode"]), int(record["first_episode"]),
                         int(record["episodes"]), int(record["first_seed"]),
                         int(record["end_seed"]))
    except (KeyError, TypeError, ValueError) as err:
        raise NdpError(f"malformed shard record in meta/ndp_il.json ({err})") from None
