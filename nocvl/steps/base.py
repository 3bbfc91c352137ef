"""What every step shares: the result it returns and the resumable loop that fills an h5 file.

A step is a function ``step(inputs…, configuration, workspace, executor) -> StepResult``: it
reads the files its inputs name, writes one cache file (or folder) named by the workspace
(:mod:`nocvl.workspace`), skips what is already there, and says how much it computed. Steps
that return more than a file subclass :class:`StepResult`. ``None`` instead of a result means
the step had nothing to do for this run (a dataset that ships its model ready).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from tqdm import tqdm

from ..executors import Executor, LocalExecutor, ShardTask
from ..images import chunks
from ..io.h5 import ResumableH5Writer


@dataclass(frozen=True)
class StepResult:
    """What a step wrote, and how much of it this call computed (0: all cached) of how many."""

    path: Path  # the cache file or folder: where the step's cost is kept in costs.json
    computed: int
    total: int


Item = TypeVar("Item")


def fill_h5(
    output: Path,
    leaf: str,
    items: Sequence[Item],
    pending: Callable[[set[str]], list[Item]],
    task: ShardTask,
    per_shard: int,
    executor: Executor | None,
    progress: str,
    unit: str,
) -> StepResult:
    """The loop every h5 writer runs: ``pending(keys already stored)`` are the items still to
    compute; they are cut into shards of ``per_shard``, mapped by ``executor`` over ``task``
    (whose ``run`` returns ``[(key, {name: array}), …]``) and added as results come back, in
    shard order. An interrupted call keeps the flushed shards; the next one computes the rest
    (:class:`~nocvl.io.h5.ResumableH5Writer`). ``items``: all of them, for the total."""
    with ResumableH5Writer(output, leaf) as writer:
        todo = pending(writer.done())
        if todo:
            with tqdm(total=len(todo), desc=progress, unit=unit, leave=False) as bar:
                for results in (executor or LocalExecutor()).map(task, list(chunks(todo, per_shard))):
                    for key, arrays in results:
                        writer.add(key, arrays)
                    bar.update(len(results))
    return StepResult(Path(output), len(todo), len(items))


def not_stored(names: Sequence[str]) -> tuple[list[str], Callable[[set[str]], list[str]]]:
    """``names`` once each, and the ``pending`` of :func:`fill_h5` for items keyed by name."""
    unique = list(dict.fromkeys(names))
    return unique, lambda done: [name for name in unique if name not in done]
