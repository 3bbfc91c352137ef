"""Leaderboard tables from hand-made runs: cells, best marks, ties, de-duplication, and
the Markdown, LaTeX and CSV renderings; plus the plots and the command."""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest

from nocvl.cli import main
from nocvl.errors import InputFileError, MissingFileError, NocvlError
from nocvl.report.leaderboard import (
    find_runs, grid, latex_escape, localization_table, query_errors, recall_table, to_csv, to_latex,
    to_markdown,
)
from nocvl.report.plots import cdf, leaderboard_plots

THRESHOLDS = [[0.25, 2.0], [0.5, 5.0], [5.0, 10.0]]
SIFT = {"name": "sift", "opencv": "4.10.0", "max_keypoints": 4096, "root": True}
MNN = {"name": "mnn", "ratio": 0.9}


def vlad(dataset: str) -> dict:
    # the vocabulary hash differs per database: it must not split the method into rows
    return {"name": "vlad", "dim": 8192, "num_clusters": 64, "vocabulary_sha256": f"{dataset}-vocab"}


NETVLAD = {"name": "netvlad", "backbone": "VGG16", "dim": 4096, "weights_sha256": "a1b2c3d4e5f6a7b8"}


def success(base: float, top: int) -> list[float]:
    """Distinct, derivable numbers for every (base, top-k, threshold) cell."""
    return [base + top, base + top + 10, base + top + 20]


def write_run(
    root: Path, dataset: str, run: str, created: str, retrieval: dict, features: dict = SIFT,
    base: float = 10.0, conditions=("night", "all"), thresholds=THRESHOLDS, logs: dict | None = None,
) -> Path:
    folder = root / dataset / run
    folder.mkdir(parents=True, exist_ok=True)
    metrics = {
        "kind": "localization", "nocvl_version": "0.1.0", "dataset": dataset, "run": run, "created": created,
        "config": {"dataset": dataset},
        "components": {"retrieval": retrieval, "db_retrieval": None, "features": features, "matcher": MNN},
        "thresholds": thresholds,
        "localization": {
            f"top{k}": {c: {"num_queries": 4, "success": success(base, k), "median_position_error_m": 0.3,
                            "median_rotation_error_deg": 1.0} for c in conditions}
            for k in (1, 5, 10)
        },
        "retrieval": {c: {"num_queries": 4, "recall": {"1": base, "5": base + 5, "10": base + 10}} for c in conditions},
    }
    (folder / "metrics.json").write_text(json.dumps(metrics))
    for k, entries in (logs or {}).items():
        (folder / "logs").mkdir(exist_ok=True)
        (folder / "logs" / f"top{k}.jsonl").write_text("".join(json.dumps(e) + "\n" for e in entries))
    return folder


def write_vpr_run(root: Path, dataset: str, run: str, created: str, retrieval: dict, recalls: dict) -> Path:
    folder = root / dataset / run
    folder.mkdir(parents=True, exist_ok=True)
    metrics = {"kind": "vpr", "dataset": dataset, "run": run, "created": created, "config": {},
               "components": {"retrieval": retrieval},
               "recall": {split: {"num_queries": 10, "recall": values} for split, values in recalls.items()}}
    (folder / "metrics.json").write_text(json.dumps(metrics))
    return folder


def cells(board) -> tuple[list[str], list[list[str]]]:
    """Flat header names and rows of cell strings, bold marked as *x*."""
    layout = grid(board)
    names = [" ".join(part for part in column if part) for column in layout.header]
    rows = [[" / ".join(f"*{p.text}*" if p.best else p.text for p in cell) for cell in row] for row in layout.rows]
    return names, rows


def row_of(names, rows, **labels) -> dict[str, str]:
    for row in rows:
        record = dict(zip(names, row))
        if all(record.get(key) == value for key, value in labels.items()):
            return record
    raise AssertionError(f"no row with {labels} in {rows}")


@pytest.fixture
def two_methods(tmp_path: Path) -> Path:
    root = tmp_path / "outputs"
    write_run(root, "synthetic_night", "vlad+sift+mnn", "2026-01-01T10:00:00+00:00", vlad("synthetic_night"), base=20)
    write_run(root, "synthetic_night", "netvlad+sift+mnn", "2026-01-01T11:00:00+00:00", NETVLAD, base=30)
    write_run(root, "aachen", "vlad+sift+mnn", "2026-01-01T12:00:00+00:00", vlad("aachen"), base=40)
    return root


def test_cells_hold_each_runs_numbers_and_mark_the_best(two_methods):
    board = localization_table(find_runs([two_methods]))
    names, rows = cells(board)
    assert len(rows) == 2  # vlad ran on two datasets, yet it is one row
    v = row_of(names, rows, retrieval="vlad")
    n = row_of(names, rows, retrieval="netvlad")
    assert (n["backbone"], n["dim"], n["weights"]) == ("VGG16", "4096", "a1b2c3d4")
    assert (v["backbone"], v["dim"], v["weights"]) == ("", "8192", "")
    for k in (1, 5, 10):
        for condition in ("night", "all"):
            # synthetic_night: netvlad (base 30) beats vlad (base 20) in every number
            column = f"synthetic_night {condition} top-{k}"
            assert n[column] == " / ".join(f"*{x:.1f}*" for x in success(30, k))
            assert v[column] == " / ".join(f"{x:.1f}" for x in success(20, k))
            # aachen: only vlad ran, so it is best there; netvlad's cell is empty
            assert v[f"aachen {condition} top-{k}"] == " / ".join(f"*{x:.1f}*" for x in success(40, k))
            assert n[f"aachen {condition} top-{k}"] == "–"
    assert (v["synthetic_night run"], v["aachen run"], n["aachen run"]) == ("vlad+sift+mnn", "vlad+sift+mnn", "–")
    # columns: top-k ascending numerically, conditions in order with "all" last
    sn = [name for name in names if name.startswith("synthetic_night ") and name.endswith(("1", "5", "10"))]
    assert sn == [f"synthetic_night {c} top-{k}" for c in ("night", "all") for k in (1, 5, 10)]


def test_ties_are_all_marked_at_the_shown_precision(tmp_path):
    root = tmp_path / "outputs"
    write_run(root, "d", "a", "2026-01-01T10:00:00+00:00", vlad("d"), base=50.0)
    write_run(root, "d", "b", "2026-01-01T10:00:00+00:00", NETVLAD, base=50.04)  # shows as the same 1-decimal value
    write_run(root, "d", "c", "2026-01-01T10:00:00+00:00", {**NETVLAD, "name": "cosplace"}, base=49.9)
    names, rows = cells(localization_table(find_runs([root])))
    column = "d night top-1"
    assert row_of(names, rows, retrieval="vlad")[column] == "*51.0* / *61.0* / *71.0*"
    assert row_of(names, rows, retrieval="netvlad")[column] == "*51.0* / *61.0* / *71.0*"
    assert row_of(names, rows, retrieval="cosplace")[column] == "50.9 / 60.9 / 70.9"


def test_duplicates_keep_the_newest_run_and_options_split_methods(tmp_path):
    root = tmp_path / "outputs"
    write_run(root, "d", "old", "2026-01-01T10:00:00+00:00", vlad("d"), base=70)
    # same method, newer, another OpenCV version: replaces "old" although its numbers are worse
    write_run(root, "d", "new", "2026-01-02T10:00:00Z", vlad("d"), {**SIFT, "opencv": "4.11.0"}, base=10)
    write_run(root, "d", "small", "2026-01-01T09:00:00+00:00", vlad("d"), {**SIFT, "max_keypoints": 1024}, base=5)
    names, rows = cells(localization_table(find_runs([root])))
    assert len(rows) == 2
    default = row_of(names, rows, features="sift (max_keypoints=4096)")
    small = row_of(names, rows, features="sift (max_keypoints=1024)")
    assert default["d run"] == "new" and default["d night top-1"] == "*11.0* / *21.0* / *31.0*"
    assert small["d run"] == "small" and small["d night top-1"] == "6.0 / 16.0 / 26.0"
    assert not any("70" in cell or "71" in cell for row in rows for cell in row)


def test_dataset_options_make_another_benchmark(tmp_path):
    root = tmp_path / "outputs"
    write_run(root, "synthetic", "vlad+sift+mnn", "2026-01-01T10:00:00+00:00", vlad("s"), base=20)
    small = write_run(tmp_path / "small", "synthetic", "vlad+sift+mnn", "2026-01-02T10:00:00+00:00", vlad("s"), base=60)
    metrics = json.loads((small / "metrics.json").read_text())
    metrics["config"]["dataset_options"] = {"scale": 0.3}
    (small / "metrics.json").write_text(json.dumps(metrics))
    default = write_run(tmp_path / "explicit", "synthetic", "vlad+sift+mnn", "2026-01-01T09:00:00+00:00",
                        vlad("s"), base=0)
    metrics = json.loads((default / "metrics.json").read_text())
    metrics["config"]["dataset_options"] = {"scale": 1.0}  # the default, given explicitly: the same benchmark
    (default / "metrics.json").write_text(json.dumps(metrics))
    names, rows = cells(localization_table(find_runs([root, tmp_path / "small", tmp_path / "explicit"])))
    (row,) = rows  # one method, two benchmarks: the newer small city does not replace the full one
    assert not any("scale=1.0" in name for name in names)
    record = dict(zip(names, row))
    assert record["synthetic night top-1"] == "*21.0* / *31.0* / *41.0*"
    assert record["synthetic (scale=0.3) night top-1"] == "*61.0* / *71.0* / *81.0*"


def test_generator_versions_are_other_benchmarks(tmp_path):
    for version, base in ((3, 20), (4, 60)):
        folder = write_run(tmp_path / f"v{version}", "synthetic", "vlad+sift+mnn",
                           f"2026-01-0{version}T10:00:00+00:00", vlad("s"), base=base)
        metrics = json.loads((folder / "metrics.json").read_text())
        (folder / "metrics.json").write_text(json.dumps({**metrics, "dataset_version": version}))
    names, (row,) = cells(localization_table(find_runs([tmp_path / "v3", tmp_path / "v4"])))
    record = dict(zip(names, row))  # the newer version does not replace the older one's numbers
    assert record["synthetic v3 night top-1"] == "*21.0* / *31.0* / *41.0*"
    assert record["synthetic v4 night top-1"] == "*61.0* / *71.0* / *81.0*"


def test_markdown_bolds_best_values(two_methods):
    text = to_markdown(localization_table(find_runs([two_methods])))
    table = [line for line in text.splitlines() if line.startswith("|")]
    header = [c.strip() for c in table[0].strip("|").split("|")]
    assert len(table) == 4 and all(len(line.strip("|").split("|")) == len(header) for line in table)
    netvlad = next(line for line in table if line.startswith("| netvlad"))
    cell = netvlad.strip("|").split("|")[header.index("synthetic_night night top-5")].strip()
    assert cell == "**35.0** / **45.0** / **55.0**"


def braces_balanced(text: str) -> bool:
    depth = 0
    for char in re.sub(r"\\[{}]", "", text):
        depth += {"{": 1, "}": -1}.get(char, 0)
        if depth < 0:
            return False
    return depth == 0


def test_latex_has_one_tabular_with_balanced_braces_and_full_rows(two_methods):
    text = to_latex(localization_table(find_runs([two_methods])))
    assert braces_balanced(text)
    assert text.count("\\begin{tabular}") == 1 and text.count("\\end{tabular}") == 1
    spec = re.search(r"\\begin\{tabular\}\{([lc]+)\}", text).group(1)
    body = text[text.index("\\toprule"):text.index("\\bottomrule")]
    rows = [line for line in body.splitlines() if line.endswith("\\\\")]
    assert len(rows) == 3 + 2  # three header levels, two methods
    for line in rows:
        spans = [int(n) for n in re.findall(r"\\multicolumn\{(\d+)\}", line)]
        cells = line[:-2].split(" & ")
        assert len(cells) - len(spans) + sum(spans) == len(spec)
    assert "synthetic\\_night" in text and "\\textbf{35.0} / \\textbf{45.0} / \\textbf{55.0}" in text
    assert latex_escape("a_b & 50% #1 {x}") == r"a\_b \& 50\% \#1 \{x\}"


def test_csv_reads_back_with_the_same_numbers(two_methods, tmp_path):
    path = tmp_path / "board.csv"
    path.write_text(to_csv(localization_table(find_runs([two_methods]))))
    frame = pd.read_csv(path, keep_default_na=False, na_values=[""])
    netvlad = frame[frame["retrieval"] == "netvlad"].iloc[0]
    vlad_row = frame[frame["retrieval"] == "vlad"].iloc[0]
    for k in (1, 5, 10):
        for t, label in enumerate(["0.25m_2deg", "0.5m_5deg", "5m_10deg"]):
            assert netvlad[f"synthetic_night/night/top-{k}/{label}"] == success(30, k)[t]
            assert vlad_row[f"aachen/all/top-{k}/{label}"] == success(40, k)[t]
            assert np.isnan(netvlad[f"aachen/all/top-{k}/{label}"])
    assert vlad_row["aachen/run"] == "vlad+sift+mnn"


def test_recall_table_combines_vpr_and_localization_runs(two_methods):
    write_vpr_run(two_methods, "tokyo247", "cosplace", "2026-01-03T00:00:00+00:00",
                  {"name": "cosplace", "backbone": "ResNet50", "dim": 2048, "weights_sha256": "ffff0000"},
                  {"night": {"1": 60.0, "5": 75.0, "10": 80.0, "20": 85.0}})
    names, rows = cells(recall_table(find_runs([two_methods])))
    cosplace = row_of(names, rows, retrieval="cosplace")
    assert [cosplace[f"tokyo247 night R@{n}"] for n in (1, 5, 10, 20)] == ["*60.0*", "*75.0*", "*80.0*", "*85.0*"]
    netvlad = row_of(names, rows, retrieval="netvlad")
    assert [netvlad[f"synthetic_night night R@{n}"] for n in (1, 5, 10)] == ["*30.0*", "*35.0*", "*40.0*"]
    assert row_of(names, rows, retrieval="vlad")["synthetic_night night R@1"] == "20.0"
    assert "features" not in names  # a retrieval table: rows are retrievers only


def test_condition_filter_and_threshold_mismatch(two_methods):
    board = localization_table(find_runs([two_methods]), conditions=["night"])
    assert {column[1] for column in board.values.columns} == {"night"}
    write_run(two_methods, "aachen", "strict", "2026-01-05T00:00:00+00:00", NETVLAD,
              thresholds=[[0.1, 1.0], [0.5, 5.0], [5.0, 10.0]])
    with pytest.raises(NocvlError, match="thresholds"):
        localization_table(find_runs([two_methods]))


def test_bad_inputs_are_friendly_errors(tmp_path):
    with pytest.raises(MissingFileError, match="no run found"):
        find_runs([tmp_path])
    folder = tmp_path / "d" / "r"
    folder.mkdir(parents=True)
    (folder / "metrics.json").write_text('{"kind": "localization",\n "dataset": }')
    with pytest.raises(InputFileError, match=r"metrics.json:2: not valid JSON"):
        find_runs([tmp_path])
    (folder / "metrics.json").write_text('{"kind": "localization", "dataset": "d"}')
    with pytest.raises(InputFileError, match="must have 'created'"):
        find_runs([folder])


def test_query_errors_count_unlocalized_as_infinite_and_skip_unknown_truth():
    entries = [
        {"query": "a", "condition": "night", "localized": True, "position_error_m": 0.1,
         "rotation_error_deg": 1.0, "success": [True, True, True]},
        {"query": "b", "condition": "night", "localized": False, "position_error_m": None,
         "rotation_error_deg": None, "success": [False, False, False]},
        {"query": "c", "condition": "day", "localized": True, "position_error_m": 3.0,
         "rotation_error_deg": 4.0, "success": [False, False, True]},
        {"query": "d", "condition": "night", "localized": True, "position_error_m": None,
         "rotation_error_deg": None, "success": None},
    ]
    position, rotation = query_errors(entries, "night")
    assert position.tolist() == [0.1, np.inf] and rotation.tolist() == [1.0, np.inf]
    assert query_errors(entries, "all")[0].tolist() == [0.1, np.inf, 3.0]
    x, y = cdf(query_errors(entries, "all")[0])
    assert x.tolist() == [0.1, 3.0] and y.tolist() == pytest.approx([100 / 3, 200 / 3])


def test_plots_are_written_per_split_and_top_k(tmp_path):
    root = tmp_path / "outputs"
    log = [{"query": f"q{i}", "condition": "night", "localized": i < 3, "position_error_m": [0.1, 0.4, 2.0][i] if i < 3 else None,
            "rotation_error_deg": [1.0, 3.0, 8.0][i] if i < 3 else None, "success": [i == 0, i < 2, i < 3]}
           for i in range(4)]
    write_run(root, "d", "a", "2026-01-01T10:00:00+00:00", vlad("d"), logs={1: log, 5: log, 10: log})
    write_run(root, "d", "b", "2026-01-01T10:00:00+00:00", NETVLAD)  # no logs: no curve, no error
    runs = find_runs([root])
    written = leaderboard_plots(localization_table(runs), tmp_path / "plots")
    assert sorted(p.name for p in written) == sorted(
        f"errors_d_{c}_top{k}.png" for c in ("night", "all") for k in (1, 5, 10))
    image = cv2.imread(str(written[0]))
    assert image is not None and image.shape[1] > 500 and image.std() > 0
    recall = leaderboard_plots(recall_table(runs), tmp_path / "plots")
    assert [p.name for p in recall] == ["recall_d_night.png", "recall_d_all.png"]


def test_command_writes_tables_and_prints_the_chosen_format(two_methods, tmp_path, capsys):
    out = tmp_path / "boards"
    assert main(["leaderboard", str(two_methods), "--output-dir", str(out), "--format", "latex", "--no-plots"]) == 0
    printed = capsys.readouterr().out
    assert printed.count("\\begin{tabular}") == 2  # localization and recall tables
    for name in ("leaderboard.md", "leaderboard.tex", "leaderboard.csv", "leaderboard_vpr.md",
                 "leaderboard_vpr.tex", "leaderboard_vpr.csv"):
        assert (out / name).stat().st_size > 0
    assert (out / "leaderboard.tex").read_text() == to_latex(localization_table(find_runs([two_methods])))
    assert main(["leaderboard", str(two_methods), "--output-dir", str(out), "--format", "html", "--no-plots"]) == 0
    page = (out / "leaderboard.html").read_text()
    assert page.count("<table") == 2 and "<b>35.0</b>" in page
    assert main(["leaderboard", str(tmp_path / "nowhere"), "--output-dir", str(out)]) == 2
    assert "nowhere" in capsys.readouterr().err
