"""Leaderboards: every run's ``metrics.json`` gathered into the NocPlace paper's two tables.

The localization table has one row per method (retrieval, backbone, dim, weights,
database retrieval, local features, matcher) and, per dataset and condition, one cell per
top-k holding the success rates at the three thresholds. The VPR table has recall@N per
dataset split. Runs of one method on one dataset count once: the newest ``created`` wins
and the table names the run folder each number comes from. pandas does the gathering,
de-duplication, pivoting and best-per-column marks; the renderers only lay out strings.
"""

from __future__ import annotations

import html
import inspect
import json
import re
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np
import pandas as pd

from ..config import canonical
from ..errors import InputFileError, MissingFileError, NocvlError
from ..io.atomic import write_text

DECIMALS = 1  # percentages are shown, and compared for the best mark, at this precision
MISSING = "–"
LOCALIZATION_COMPONENTS = ("retrieval", "db_retrieval", "features", "matcher")
VPR_COMPONENTS = ("retrieval", "db_retrieval")
# Identity keys that do not make a different method: library versions, and hashes of
# what a method learns from each dataset (a VLAD vocabulary differs per database).
VERSION_KEYS = frozenset({"opencv", "torch", "kornia", "pycolmap", "faiss", "numpy", "version"})
RETRIEVAL_COLUMNS = {"backbone": "backbone", "dim": "dim", "weights_sha256": "weights"}


# -- runs -------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunRecord:
    """One run folder and its parsed ``metrics.json``."""

    path: Path
    metrics: dict[str, Any]
    created: datetime

    @property
    def kind(self) -> str:
        return self.metrics["kind"]

    @property
    def dataset(self) -> str:
        """The dataset's name, with its generator version and the options it was made with
        (``synthetic v4 (scale=0.3)``): the same name from another generator version or
        under other options is another benchmark, never the same column."""
        name = self.metrics["dataset"]
        if self.metrics.get("dataset_version") is not None:
            name += f" v{self.metrics['dataset_version']}"
        options = non_default_options(self.metrics["dataset"],
                                      (self.metrics.get("config") or {}).get("dataset_options") or {})
        if not options:
            return name
        return f"{name} ({', '.join(f'{k}={v}' for k, v in sorted(options.items()))})"

    @property
    def name(self) -> str:
        return self.path.name


def non_default_options(dataset: str, options: Mapping[str, Any]) -> dict[str, Any]:
    """The options that make a run's dataset differ from the registered dataset's defaults
    (``scale=1.0`` given explicitly is the default city, the same benchmark)."""
    from ..datasets import DATASETS

    try:
        parameters = inspect.signature(DATASETS.load(dataset).load).parameters
    except (NocvlError, TypeError, ValueError):  # not registered here: every option counts
        return dict(options)
    return {key: value for key, value in options.items()
            if key not in parameters or parameters[key].default != value}


REQUIRED_KEYS = {
    "localization": ("dataset", "created", "components", "thresholds", "localization"),
    "vpr": ("dataset", "created", "components", "recall"),
}


def load_run(path: Path | str) -> RunRecord:
    """A run from its folder (or its ``metrics.json``), with errors that name the file."""
    path = Path(path)
    metrics_path = path if path.name == "metrics.json" else path / "metrics.json"
    if not metrics_path.exists():
        raise MissingFileError(metrics_path, "pass a run folder that holds metrics.json (finish the run first)")
    try:
        metrics = json.loads(metrics_path.read_text())
    except json.JSONDecodeError as error:
        raise InputFileError(
            metrics_path, error.lineno, f"not valid JSON ({error.msg})", "rerun the evaluation to rewrite it"
        ) from None
    kind = metrics.get("kind") if isinstance(metrics, dict) else None
    if kind not in REQUIRED_KEYS:
        raise InputFileError(
            metrics_path, None, f"'kind' is {kind!r}, not one of {', '.join(REQUIRED_KEYS)}",
            "pass metrics.json files written by `nocvl run` or a VPR evaluation",
        )
    for key in REQUIRED_KEYS[kind]:
        if key not in metrics:
            raise InputFileError(
                metrics_path, None, f"a {kind} metrics file must have '{key}'",
                "rerun the evaluation with this nocvl version to rewrite it",
            )
    try:
        created = datetime.fromisoformat(metrics["created"].replace("Z", "+00:00"))
    except (AttributeError, ValueError):
        raise InputFileError(
            metrics_path, None, f"'created' is {metrics['created']!r}, not an ISO 8601 time",
            "write it as e.g. 2026-12-14T17:20:00+00:00",
        ) from None
    if created.tzinfo is None:
        created = created.replace(tzinfo=timezone.utc)
    return RunRecord(metrics_path.parent, metrics, created)


def find_runs(paths: Iterable[Path | str]) -> list[RunRecord]:
    """Runs under each path: a run folder, a ``metrics.json``, or a folder searched for them."""
    runs: list[RunRecord] = []
    for path in map(Path, paths):
        if path.name == "metrics.json" or (path / "metrics.json").exists():
            runs.append(load_run(path))
        elif path.is_dir():
            runs += [load_run(found) for found in sorted(path.rglob("metrics.json"))]
        else:
            raise MissingFileError(path, "pass run folders or the outputs/ folder that holds them")
    if not runs:
        raise MissingFileError(
            "metrics.json", f"no run found under {', '.join(map(str, paths))}; run `nocvl run` first"
        )
    return runs


def read_query_log(run_dir: Path, top_k: int) -> list[dict[str, Any]]:
    """``logs/top{k}.jsonl``: one record per query; empty when the run has no such log."""
    return read_jsonl(run_dir / "logs" / f"top{top_k}.jsonl")


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    records = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as error:
            raise InputFileError(
                path, number, f"not valid JSON ({error.msg})", "rerun the localization step to rewrite the log"
            ) from None
    return records


def query_errors(entries: Sequence[Mapping[str, Any]], condition: str) -> tuple[np.ndarray, np.ndarray]:
    """(position m, rotation °) errors of the queries of ``condition`` that have ground truth;
    a query that was not localized counts as infinitely wrong, so a CDF stays honest."""
    positions, rotations = [], []
    for entry in entries:
        if condition != "all" and entry.get("condition") != condition:
            continue
        if not entry.get("success") or any(flag is None for flag in entry["success"]):
            continue  # no ground truth for this query
        position, rotation = entry.get("position_error_m"), entry.get("rotation_error_deg")
        positions.append(np.inf if position is None else float(position))
        rotations.append(np.inf if rotation is None else float(rotation))
    return np.asarray(positions, dtype=np.float64), np.asarray(rotations, dtype=np.float64)


def top_ks(run: RunRecord) -> list[int]:
    """The k of every ``top{k}`` in a localization run, ascending."""
    return sorted(int(key.removeprefix("top")) for key in run.metrics.get("localization", {}))


def threshold_label(threshold: Sequence[float]) -> str:
    return f"({threshold[0]:g}m,{threshold[1]:g}°)"


def threshold_key(threshold: Sequence[float]) -> str:
    """ASCII column name of a threshold, for CSV headers."""
    return f"{threshold[0]:g}m_{threshold[1]:g}deg"


def ordered_splits(splits: Iterable[str]) -> list[str]:
    """Conditions in first-seen order, with "all" last."""
    unique = list(dict.fromkeys(splits))
    return [s for s in unique if s != "all"] + (["all"] if "all" in unique else [])


# -- methods ----------------------------------------------------------------------------


def component_key(component: Mapping[str, Any] | None) -> dict[str, Any]:
    """What makes two runs' component the same: its name and options, without library
    versions and per-dataset hashes."""
    if not component:
        return {}
    return {
        key: value
        for key, value in canonical(dict(component)).items()
        if key not in VERSION_KEYS and not (key.endswith("_sha256") and key != "weights_sha256")
    }


def method_key(run: RunRecord, components: Sequence[str]) -> str:
    """A hashable identity of a run's method (its components' keys as canonical JSON)."""
    keys = {name: component_key(run.metrics["components"].get(name)) for name in components}
    return json.dumps(keys, sort_keys=True)


def _value(identity: Mapping[str, Any], key: str) -> str:
    """An option as shown: weights hashes cut to 8 characters, absent options empty."""
    value = identity.get(key)
    if value is None:
        return ""
    return str(value)[:8] if key == "weights_sha256" else str(value)


def _varying_options(identities: Iterable[Mapping[str, Any]]) -> dict[str, set[str]]:
    """Per component name, the options whose values differ among the methods using it."""
    by_name: dict[str, list[Mapping[str, Any]]] = {}
    for identity in identities:
        if identity:
            by_name.setdefault(identity["name"], []).append(identity)
    return {
        name: {
            option for option in set().union(*members)
            if len({json.dumps(member.get(option)) for member in members}) > 1
        }
        for name, members in by_name.items()
    }


def _label(identity: Mapping[str, Any], shown: set[str], always: Sequence[str] = ()) -> str:
    """``name (fixed parts, option=value…)``: ``always`` keys first, then the ``shown`` ones."""
    if not identity:
        return ""
    parts = [_value(identity, key) for key in always if key in identity]
    parts += [f"{key}={_value(identity, key)}" for key in sorted(shown - set(always))]
    return f"{identity['name']} ({', '.join(parts)})" if parts else identity["name"]


def method_labels(keys: Sequence[str]) -> pd.DataFrame:
    """Readable label columns per method. An option is shown only where it tells apart two
    methods that use the same component (``sift (max_keypoints=2048)`` vs ``…=4096``); the
    retriever's backbone, dim and weights get columns of their own. Empty columns are dropped."""
    parsed = [json.loads(key) for key in keys]
    components = list(parsed[0]) if parsed else []
    rows: list[dict[str, str]] = [{} for _ in parsed]
    for component in components:
        identities = [method[component] for method in parsed]
        varying = _varying_options(identities)
        for row, identity in zip(rows, identities):
            shown = varying.get(identity.get("name", ""), set())
            if component == "retrieval":
                row["retrieval"] = _label(identity, shown - set(RETRIEVAL_COLUMNS))
                for option, column in RETRIEVAL_COLUMNS.items():
                    row[column] = _value(identity, option)
            elif component == "db_retrieval":
                row["db retrieval"] = _label(identity, shown, list(RETRIEVAL_COLUMNS))
            else:
                row[component] = _label(identity, shown)
    order = ["retrieval", *RETRIEVAL_COLUMNS.values(), "db retrieval", "features", "matcher"]
    frame = pd.DataFrame(rows, index=list(keys), dtype=object)
    frame = frame[[column for column in order if column in frame]]
    return frame.loc[:, (frame != "").any(axis=0)]


# -- tables -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Leaderboard:
    """One table: numbers per method (rows) and column, and the run each came from.

    ``values`` columns are (dataset, split, group, metric): a displayed cell is one
    (dataset, split, group) and holds its metrics joined by " / " (the three thresholds
    of a top-k; one recall@N)."""

    kind: str  # "localization" or "recall"
    title: str
    labels: pd.DataFrame  # index: method key; readable label columns
    values: pd.DataFrame  # index: method key; columns MultiIndex (dataset, split, group, metric); %
    runs: pd.DataFrame  # index: method key; columns: dataset → run folder path ("" where none)
    note: str

    def best(self) -> pd.DataFrame:
        """True where a value is the column's best at the shown precision (ties included)."""
        rounded = self.values.round(DECIMALS)
        return rounded.eq(rounded.max(axis=0)) & self.values.notna()

    def method_name(self, method: str) -> str:
        """All of a row's labels in one line, for plot legends."""
        return " + ".join(value for value in self.labels.loc[method] if value)

    def run_names(self) -> pd.DataFrame:
        return self.runs.map(lambda path: Path(path).name if path else "")


def newest_runs(runs: Iterable[RunRecord], components: Sequence[str]) -> list[RunRecord]:
    """One run per (method, dataset): the newest ``created`` (then the last path) wins."""
    runs = list(runs)
    frame = pd.DataFrame(
        {
            "method": [method_key(run, components) for run in runs],
            "dataset": [run.dataset for run in runs],
            "created": [run.created for run in runs],
            "path": [str(run.path) for run in runs],
            "position": range(len(runs)),
        }
    )
    frame = frame.sort_values(["created", "path"]).drop_duplicates(["method", "dataset"], keep="last")
    return [runs[i] for i in sorted(frame["position"])]


def _localization_values(run: RunRecord, conditions: set[str] | None) -> Iterator[tuple[tuple[str, ...], float]]:
    thresholds = run.metrics["thresholds"]
    for top in top_ks(run):
        for split, numbers in run.metrics["localization"][f"top{top}"].items():
            if conditions is not None and split not in conditions:
                continue
            for threshold, value in zip(thresholds, numbers["success"]):
                yield (split, f"top-{top}", threshold_key(threshold)), value


def _recall_values(run: RunRecord, conditions: set[str] | None) -> Iterator[tuple[tuple[str, ...], float]]:
    splits = run.metrics["recall"] if run.kind == "vpr" else (run.metrics.get("retrieval") or {})
    for split, numbers in splits.items():
        if conditions is not None and split not in conditions:
            continue
        for n, value in sorted(numbers["recall"].items(), key=lambda item: int(item[0])):
            yield (split, f"R@{n}", ""), value


def _group_order(group: str) -> int:
    return int(re.sub(r"\D", "", group))


def _build(
    kind: str, title: str, runs: list[RunRecord], components: Sequence[str], values_of, note: str,
    conditions: set[str] | None,
) -> Leaderboard | None:
    winners = newest_runs(runs, components)
    records, run_names = [], []
    for run in winners:
        key = method_key(run, components)
        run_names.append({"method": key, "dataset": run.dataset, "run": str(run.path)})
        for (split, group, metric), value in values_of(run, conditions):
            records.append(
                {"method": key, "dataset": run.dataset, "split": split, "group": group,
                 "metric": metric, "value": np.nan if value is None else float(value)}
            )
    if not records:
        return None
    long = pd.DataFrame(records)
    values = long.pivot(index="method", columns=["dataset", "split", "group", "metric"], values="value")
    metric_order = list(dict.fromkeys(long["metric"]))
    split_order = ordered_splits(long["split"])
    columns = sorted(
        values.columns,
        key=lambda c: (c[0], split_order.index(c[1]), _group_order(c[2]), metric_order.index(c[3])),
    )
    labels = method_labels(list(values.index))
    order = labels.sort_values(list(labels.columns)).index if len(labels.columns) else labels.index
    runs_frame = pd.DataFrame(run_names).pivot(index="method", columns="dataset", values="run")
    datasets = sorted({c[0] for c in columns})
    return Leaderboard(
        kind=kind,
        title=title,
        labels=labels.loc[order],
        values=values.loc[order, pd.MultiIndex.from_tuples(columns, names=values.columns.names)],
        runs=runs_frame.reindex(index=order, columns=datasets).fillna(""),
        note=note,
    )


def _check_thresholds(runs: list[RunRecord]) -> list[list[float]]:
    """The thresholds shared by all localization runs; comparing other ones is meaningless."""
    first = runs[0]
    for run in runs[1:]:
        if [list(t) for t in run.metrics["thresholds"]] != [list(t) for t in first.metrics["thresholds"]]:
            raise NocvlError(
                f"{run.path / 'metrics.json'} uses thresholds {run.metrics['thresholds']} but "
                f"{first.path / 'metrics.json'} uses {first.metrics['thresholds']}. "
                "Fix: make one leaderboard per threshold set (pass only the runs that share one)"
            )
    return first.metrics["thresholds"]


def localization_table(runs: Iterable[RunRecord], conditions: Iterable[str] | None = None) -> Leaderboard | None:
    """The localization table of the localization runs among ``runs`` (None when none)."""
    runs = [run for run in runs if run.kind == "localization"]
    if not runs:
        return None
    thresholds = _check_thresholds(newest_runs(runs, LOCALIZATION_COMPONENTS))
    note = (
        "Each cell: % of queries localized within " + " / ".join(map(threshold_label, thresholds))
        + " from the top-k retrieved images."
    )
    return _build("localization", "Localization", runs, LOCALIZATION_COMPONENTS, _localization_values, note,
                  set(conditions) if conditions else None)


def recall_table(runs: Iterable[RunRecord], conditions: Iterable[str] | None = None) -> Leaderboard | None:
    """Recall@N of every run's retrieval (VPR runs, and the retrieval step of localization runs)."""
    note = "Recall@N: % of queries with a database image within 25 m among the top N retrieved."
    return _build("recall", "Retrieval recall", list(runs), VPR_COMPONENTS, _recall_values, note,
                  set(conditions) if conditions else None)


# -- display cells ----------------------------------------------------------------------


@dataclass(frozen=True)
class Part:
    """One number of a cell, as text, and whether it is the column's best."""

    text: str
    best: bool = False


@dataclass(frozen=True)
class Grid:
    """A table laid out for display: a header of equal-depth tuples and rows of cells."""

    header: list[tuple[str, str, str]]
    rows: list[list[tuple[Part, ...]]]


def grid(board: Leaderboard) -> Grid:
    """Label columns, then per dataset its run column and its (split, group) cells."""
    best, run_names = board.best(), board.run_names()
    header: list[tuple[str, str, str]] = [("", "", column) for column in board.labels.columns]
    cell_columns: list[tuple[str, tuple[str, str, str]] | tuple[str, None]] = []
    for dataset in board.runs.columns:
        header.append((dataset, "", "run"))
        cell_columns.append((dataset, None))
        for dataset_, split, group in dict.fromkeys(c[:3] for c in board.values.columns if c[0] == dataset):
            header.append((dataset_, split, group))
            cell_columns.append((dataset, (dataset_, split, group)))
    rows = []
    for method in board.values.index:
        row = [(Part(str(board.labels.at[method, column])),) for column in board.labels.columns]
        for dataset, cell in cell_columns:
            if cell is None:
                row.append((Part(run_names.at[method, dataset] or MISSING),))
                continue
            metrics = [c for c in board.values.columns if c[:3] == cell]
            parts = tuple(
                Part(MISSING) if pd.isna(board.values.at[method, c])
                else Part(f"{board.values.at[method, c]:.{DECIMALS}f}", bool(best.at[method, c]))
                for c in metrics
            )
            row.append((Part(MISSING),) if all(part.text == MISSING for part in parts) else parts)
        rows.append(row)
    return Grid(header, rows)


def header_spans(header: Sequence[tuple[str, ...]], level: int) -> list[tuple[str, int]]:
    """(text, width) runs of adjacent columns that share a header down to ``level``."""
    spans: list[tuple[str, int]] = []
    previous: tuple[str, ...] | None = None
    for column in header:
        prefix = column[: level + 1]
        if spans and prefix == previous and prefix[-1]:
            spans[-1] = (spans[-1][0], spans[-1][1] + 1)
        else:
            spans.append((prefix[-1], 1))
        previous = prefix
    return spans


# -- renderers --------------------------------------------------------------------------


def _join(parts: tuple[Part, ...], bold) -> str:
    return " / ".join(bold(part.text) if part.best else part.text for part in parts)


def to_markdown(board: Leaderboard) -> str:
    """A GitHub Markdown table: best values in bold."""
    layout = grid(board)

    def escape(text: str) -> str:
        return text.replace("|", "\\|")

    names = [" ".join(part for part in column if part) for column in layout.header]
    lines = [
        f"### {board.title}",
        "",
        "| " + " | ".join(escape(name) for name in names) + " |",
        "|" + "|".join("---" if column[0] == "" else ":---:" for column in layout.header) + "|",
    ]
    for row in layout.rows:
        cells = [_join(tuple(Part(escape(p.text), p.best) for p in cell), lambda t: f"**{t}**") for cell in row]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", f"{board.note} Best per column in bold (ties included). run: the run folder each row's "
              "numbers come from (the newest of duplicates).", ""]
    return "\n".join(lines)


LATEX_SPECIAL = {
    "\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
    "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "°": r"$^\circ$", MISSING: "--",
}


def latex_escape(text: str) -> str:
    return "".join(LATEX_SPECIAL.get(char, char) for char in text)


def to_latex(board: Leaderboard) -> str:
    """A booktabs ``tabular``: dataset and split headers span their columns, best in \\textbf."""
    layout = grid(board)
    width = len(layout.header)
    label_count = sum(1 for column in layout.header if column[0] == "")
    lines = [
        f"% nocvl leaderboard: {latex_escape(board.title)}. Needs \\usepackage{{booktabs}}.",
        f"% {latex_escape(board.note)} Best per column in bold (ties included).",
        "\\begin{tabular}{" + "l" * label_count + "c" * (width - label_count) + "}",
        "\\toprule",
    ]
    for level in range(3):
        spans, cells, rules, start = header_spans(layout.header, level), [], [], 1
        for text, span in spans:
            content = latex_escape(text)
            cells.append(content if span == 1 else f"\\multicolumn{{{span}}}{{c}}{{{content}}}")
            if text and level < 2:
                rules.append(f"\\cmidrule(lr){{{start}-{start + span - 1}}}")
            start += span
        lines.append(" & ".join(cells) + " \\\\")
        if rules:
            lines.append(" ".join(rules))
    lines.append("\\midrule")
    for row in layout.rows:
        cells = [
            _join(tuple(Part(latex_escape(p.text), p.best) for p in cell), lambda t: f"\\textbf{{{t}}}")
            for cell in row
        ]
        lines.append(" & ".join(cells) + " \\\\")
    lines += ["\\bottomrule", "\\end{tabular}", ""]
    return "\n".join(lines)


def to_html(board: Leaderboard) -> str:
    """An HTML ``<table>`` fragment: header cells span their columns, best in <b>."""
    layout = grid(board)
    lines = [f'<table class="leaderboard"><caption>{html.escape(board.title)}</caption>', "<thead>"]
    for level in range(3):
        cells = "".join(
            f"<th colspan=\"{span}\">{html.escape(text)}</th>" if span > 1 else f"<th>{html.escape(text)}</th>"
            for text, span in header_spans(layout.header, level)
        )
        lines.append(f"<tr>{cells}</tr>")
    lines.append("</thead><tbody>")
    for row in layout.rows:
        cells = "".join(
            "<td>" + _join(tuple(Part(html.escape(p.text), p.best) for p in cell), lambda t: f"<b>{t}</b>") + "</td>"
            for cell in row
        )
        lines.append(f"<tr>{cells}</tr>")
    lines += ["</tbody></table>", f"<p class=\"note\">{html.escape(board.note)} Best per column in bold "
              "(ties included); run: the run folder each row's numbers come from.</p>"]
    return "\n".join(lines)


def flat_frame(board: Leaderboard) -> pd.DataFrame:
    """Numbers in flat columns ``dataset/split/group[/metric]`` with label and run columns,
    for CSV: machine-readable, one number per cell, full precision."""
    frame = board.labels.copy()
    for dataset in board.runs.columns:
        frame[f"{dataset}/run"] = board.run_names()[dataset]
        for column in (c for c in board.values.columns if c[0] == dataset):
            frame["/".join(part for part in column if part)] = board.values[column]
    return frame.reset_index(drop=True)


def to_csv(board: Leaderboard) -> str:
    return flat_frame(board).to_csv(index=False)


RENDERERS = {"md": to_markdown, "latex": to_latex, "csv": to_csv}
SUFFIXES = {"md": ".md", "latex": ".tex", "csv": ".csv"}


def write_tables(boards: Mapping[str, Leaderboard], output_dir: Path) -> list[Path]:
    """``<output_dir>/<stem>.{md,tex,csv}`` for each table stem; returns the paths."""
    written = []
    for stem, board in boards.items():
        for name, render in RENDERERS.items():
            path = output_dir / f"{stem}{SUFFIXES[name]}"
            write_text(path, render(board))
            written.append(path)
    return written
