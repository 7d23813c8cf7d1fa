"""`rf study summary RESULTS.csv`: task time per condition and paired tests between conditions.

As the paper reports: Wilcoxon signed-rank tests between each pair of conditions (paired by
participant, completed trials only) with Holm's step-down correction for the number of pairs.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import pathlib
import statistics

from scipy import stats


@dataclasses.dataclass(frozen=True)
class ConditionSummary:
    condition: str
    n: int
    mean_s: float
    sd_s: float | None
    median_s: float


@dataclasses.dataclass(frozen=True)
class PairTest:
    a: str
    b: str
    n: int  # participants with both
    statistic: float
    p: float
    p_holm: float


def holm(p_values: list[float]) -> list[float]:
    """Holm–Bonferroni adjusted p-values, in the input order."""
    m = len(p_values)
    order = sorted(range(m), key=lambda i: p_values[i])
    adjusted = [0.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        adjusted[i] = running
    return adjusted


def read_task_times(path: pathlib.Path) -> dict[str, dict[str, float]]:
    """{condition: {participant: task time s}} of completed trials (a repeated trial: its last run)."""
    times: dict[str, dict[str, float]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row.get("status") != "completed" or not row.get("task_time_s") or row.get("practice") == "True":
                continue
            times.setdefault(row["condition"], {})[row["participant"]] = float(row["task_time_s"])
    return times


def summarise(path: pathlib.Path) -> tuple[list[ConditionSummary], list[PairTest]]:
    times = read_task_times(path)
    summaries = [
        ConditionSummary(c, len(v), statistics.fmean(v.values()),
                         statistics.stdev(v.values()) if len(v) >= 2 else None, statistics.median(v.values()))
        for c, v in sorted(times.items())
    ]
    raw: list[tuple[str, str, int, float, float]] = []
    for a, b in itertools.combinations(sorted(times), 2):
        both = sorted(set(times[a]) & set(times[b]))
        if len(both) < 2:
            continue
        x, y = [times[a][p] for p in both], [times[b][p] for p in both]
        if all(u == v for u, v in zip(x, y)):
            raw.append((a, b, len(both), 0.0, 1.0))
            continue
        result = stats.wilcoxon(x, y)
        raw.append((a, b, len(both), float(result.statistic), float(result.pvalue)))
    adjusted = holm([r[4] for r in raw])
    return summaries, [PairTest(a, b, n, s, p, q) for (a, b, n, s, p), q in zip(raw, adjusted)]
