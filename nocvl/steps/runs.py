"""A run's own folder: its configuration record, the refusal to mix two configurations in
one folder, the cached-metrics check, and the one-line report of each step with what it
cost (:mod:`nocvl.steps.cost`)."""

from __future__ import annotations

import ctypes
import functools
import json
import logging
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from ..config import stable_hash
from ..errors import ConfigError
from ..executors import ExecutorConfig
from ..io.atomic import write_json
from ..io.paths import safe_component
from ..options import from_options
from ..retrieval.index import IndexConfig
from .base import StepResult
from .cost import Ledger, Mark, device, load_average, step_cost

logger = logging.getLogger("nocvl.pipeline")


@dataclass
class RunResult:
    run_dir: Path
    metrics: dict[str, Any]
    steps: list[str] = field(default_factory=list)  # one line per step: "cached" or "computed N of M"


def index_config(options: dict[str, Any]) -> IndexConfig:
    return from_options(IndexConfig, options, "--search-opt")


Result = TypeVar("Result", bound=StepResult | None)


@dataclass
class StepLog:
    """One line per step, "cached" or "computed N of M", logged as it is added, and each
    step's cost: the wall and CPU seconds since the previous line (work between two lines
    that has no line of its own, such as the database search, counts to the next step).
    ``ledger``: the workspace's ``costs.json``, where a cached step finds its original cost;
    it keeps the costs of cache files, so outputs in ``run_dir`` (the run's own) are not in it."""

    ledger_path: Path | None = None
    run_dir: Path | None = None
    lines: list[str] = field(default_factory=list)
    costs: list[dict[str, Any]] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.ledger = Ledger(self.ledger_path)
        self.load_start = load_average()
        self.mark = Mark.now()

    def add(self, name: str, result: Result) -> Result:
        """Log a step's result and hand it back; nothing for a step that did not run (``None``)."""
        if result is not None:
            own = self.run_dir is not None and result.path.is_relative_to(self.run_dir)
            self.record(name, result.computed, result.total, None if own else result.path)
        return result

    def record(self, name: str, computed: int, total: int, output: Path | None = None) -> None:
        release_free_memory()  # first, so that the line marks where the next step's memory starts
        self.costs.append(step_cost(name, self.mark, computed, total, self.ledger, output, self.costs))
        line = f"{name}: {'cached' if computed == 0 else f'computed {computed} of {total}'}"
        self.lines.append(line)
        logger.info(line)
        self.mark = Mark.now()

    def cost(self, executor: ExecutorConfig, num_database: int, num_queries: int) -> dict[str, Any]:
        """metrics.json's ``cost``: the steps so far, where they ran and the machine's load."""
        return {
            "steps": self.costs,
            "executor": executor.record(),
            "device": device(),
            "load_average": {"start": self.load_start, "end": load_average()},
            "cpu_count": os.cpu_count(),
            "num_database": num_database,
            "num_queries": num_queries,
        }


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    try:
        return ctypes.CDLL(None).malloc_trim  # glibc; absent on macOS and musl
    except (AttributeError, OSError):
        return None


def release_free_memory() -> None:
    """Hand the heap's free pages back to the system (glibc's ``malloc_trim``; nothing
    elsewhere). glibc keeps what a step freed: after the reference model's triangulation
    of 1,000 images a run held 828 MiB resident, 219 MiB of it in use."""
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def comparable(record: dict[str, Any]) -> str:
    """Hash of a run record, ignoring what does not change results: overwrite, the executor,
    and the components' float32 device (see :mod:`nocvl.devices`)."""
    config = {
        k: without_device(v) if k in COMPONENTS else v
        for k, v in record["config"].items()
        if k != "overwrite"
    }
    return stable_hash({k: v for k, v in {**record, "config": config}.items() if k != "executor"})


COMPONENTS = ("retrieval", "db_retrieval", "features", "matcher", "query_translation")


def without_device(component: Any) -> Any:
    if not isinstance(component, dict):
        return component
    return {**component, "options": {k: v for k, v in component.get("options", {}).items() if k != "device"}}


def prepare_run_dir(run_dir: Path, record: dict[str, Any], executor: ExecutorConfig, overwrite: bool) -> None:
    """Refuse a folder that holds a run of another configuration; record this one."""
    config_path = run_dir / "config.json"
    if overwrite and run_dir.exists():
        shutil.rmtree(run_dir)
    if config_path.exists() and comparable(json.loads(config_path.read_text())) != comparable(record):
        raise ConfigError(
            f"{run_dir} holds a run with another configuration "
            f"(see {config_path}); pass --run-name NAME or --overwrite"
        )
    write_json(config_path, {**record, "executor": executor.record()})


def cached_metrics(run_dir: Path, run_key: str) -> dict[str, Any] | None:
    path = run_dir / "metrics.json"
    if path.exists():
        metrics = json.loads(path.read_text())
        if metrics.get("run_key") == run_key:
            return metrics
    return None


def run_folder(output_root: Path, dataset_name: str, run_name: str) -> Path:
    """``<output_root>/<dataset>/<run>``; both names must be one folder name each, so a run
    never writes outside its output root."""
    return (
        output_root
        / safe_component(dataset_name, "the dataset's name")
        / safe_component(run_name, "--run-name")
    )
