"""``nocvl datasets``: every known dataset, whether it is present, and where to get it."""

from __future__ import annotations

import argparse
from pathlib import Path

from .run import default_data_root


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-root", type=Path, default=default_data_root())


def run(args: argparse.Namespace) -> int:
    from ..datasets import DATASETS

    for name in DATASETS.names():
        spec = DATASETS.load(name)
        missing = spec.missing_files(args.data_root)
        state = "present" if not missing else f"missing {len(missing)} file(s), e.g. {missing[0]}"
        print(f"{name:<24} {state}\n{'':<24} {spec.description} — {spec.url}")
    return 0
