"""A digest of every result under an output root, to show that a change keeps results identical.

Hashes the results and pairs files (bytes), every dataset of every h5 file (names and array
bytes, not HDF5's layout) and metrics.json without what differs from run to run by nature
(``created``, ``cost``, ``run_key``, ``executor``, ``dataset_root``, the output and pairs roots).
Cache names are printed with their 10-digit hashes replaced by ``H``, so two output roots
compare by content. Run the same commands into two output roots (before and after a change),
then ``diff`` the two digests::

    python benchmarks/output_digest.py outputs-before > before.json
    python benchmarks/output_digest.py outputs-after > after.json
    diff before.json after.json && echo identical
"""

from __future__ import annotations

import argparse
import hashlib
import json
import re
from pathlib import Path
from typing import Any

import h5py
import numpy as np

VARIES = {"created", "cost", "run_key", "executor", "dataset_root", "output_root", "pairs_root"}


def h5_digest(path: Path) -> str:
    digest = hashlib.sha256()
    with h5py.File(path, "r") as handle:
        names: list[str] = []
        handle.visititems(lambda name, node: names.append(name) if isinstance(node, h5py.Dataset) else None)
        for name in sorted(names):
            digest.update(name.encode())
            digest.update(np.ascontiguousarray(handle[name][()]).tobytes())
    return digest.hexdigest()[:16]


def without_varying(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: without_varying(v) for k, v in value.items() if k not in VARIES}
    if isinstance(value, list):
        return [without_varying(v) for v in value]
    return value


def digest(root: Path) -> dict[str, str]:
    found: dict[str, str] = {}
    for path in sorted(root.rglob("*")):
        relative = path.relative_to(root).as_posix()
        if not path.is_file() or "/tmp/" in relative:
            continue
        if path.suffix == ".h5":
            found[relative] = h5_digest(path)
        elif path.name == "metrics.json":
            text = json.dumps(without_varying(json.loads(path.read_text())), sort_keys=True)
            found[relative] = hashlib.sha256(text.encode()).hexdigest()[:16]
        elif path.suffix in (".txt", ".bin"):
            found[relative] = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return {re.sub(r"-[0-9a-f]{10}(?=[./]|$)", "-H", name): value for name, value in found.items()}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("output_root", type=Path)
    print(json.dumps(digest(parser.parse_args().output_root), indent=1, sort_keys=True))


if __name__ == "__main__":
    main()
