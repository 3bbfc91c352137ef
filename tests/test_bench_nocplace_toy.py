"""The toy NocPlace benchmark's aggregation over seeds, on made-up per-seed rows (no training)."""

import importlib.util
import statistics
import sys
from pathlib import Path

import pytest

PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_nocplace_toy.py"
spec = importlib.util.spec_from_file_location("bench_nocplace_toy", PATH)
assert spec is not None and spec.loader is not None
toy = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = toy  # dataclasses look their module up there
spec.loader.exec_module(toy)

LABELS = ("day model (CosPlace objective)", "NocPlace (IKT code)", "NocPlace + PDC (database: day)")


def rows(day: tuple[float, float, float], night: tuple[float, float, float]) -> list[dict]:
    """One seed's three rows: day and night R@1 of the day model, NocPlace and PDC."""
    return [
        {"model": m, "day R@1": d, "night R@1": n, "photometric night R@1": n + 5}
        for m, d, n in zip(LABELS, day, night)
    ]


PER_SEED = {
    0: rows((70.0, 66.0, 70.0), (40.0, 52.0, 55.0)),  # NocPlace: night +12, day -4
    1: rows((74.0, 72.0, 74.0), (42.0, 48.0, 54.0)),  # NocPlace: night +6, day -2
    2: rows((72.0, 70.0, 72.0), (44.0, 53.0, 58.0)),  # NocPlace: night +9, day -2
}


def test_gains_are_per_seed_differences_to_the_day_model():
    assert toy.gains(PER_SEED, 1, "night R@1") == [12.0, 6.0, 9.0]
    assert toy.gains(PER_SEED, 2, "day R@1") == [0.0, 0.0, 0.0]


def test_spread_is_mean_sample_std_and_range():
    values = [12.0, 6.0, 9.0]
    text = toy.spread(values, "+")
    assert text.startswith(f"{statistics.fmean(values):+6.1f} ± {statistics.stdev(values):4.1f}")
    assert text.endswith("(+6.0 to +12.0)")
    assert toy.spread([40.0]) == "  40.0 ±   –  (40.0 to 40.0)"  # one seed: no spread


def test_aggregate_table_has_a_line_per_model_and_per_gain():
    lines = toy.aggregate_table(PER_SEED).splitlines()
    assert lines[0].startswith("over seeds 0, 1, 2")
    nocplace = next(line for line in lines if line.startswith(LABELS[1]))
    assert toy.spread([66.0, 72.0, 70.0]) in nocplace  # day R@1 over the seeds
    gain = next(line for line in lines if line.startswith("gain NocPlace + PDC − day model"))
    assert toy.spread([15.0, 12.0, 14.0], "+") in gain  # PDC's night gains


@pytest.mark.parametrize("seeds", [(0, 1, 2), (1,)])
def test_verdicts_judge_the_mean_gains_and_count_the_seeds(seeds):
    subset = {s: PER_SEED[s] for s in seeds}
    nocplace, pdc = toy.verdicts(subset)
    if seeds == (0, 1, 2):  # NocPlace: night mean +9 (1 of 3 seeds ≥ +10), day mean -2.7 (2 of 3 ≥ -3)
        assert "mean night R@1  +9.0 points (need ≥ +10: NO; 1 of 3 seeds)" in nocplace
        assert "mean day R@1  -2.7 points (need ≥ -3: yes; 2 of 3 seeds)" in nocplace
        assert "(need ≥ +10: yes; 3 of 3 seeds)" in pdc and "(need ≥ -3: yes; 3 of 3 seeds)" in pdc
    else:
        assert "+6.0 points (need ≥ +10: NO; 0 of 1 seeds)" in nocplace
