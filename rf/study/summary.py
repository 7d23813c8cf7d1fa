"""`rf study summary RESULTS.csv [--questionnaire FILE ...]`: per measure, per condition, and
paired tests between conditions.

As the paper reports: Wilcoxon signed-rank tests between each pair of conditions (paired by
participant, completed non-practice trials; a redone trial counts with its last run), with Holm's
step-down correction over the pairs of one measure. Per pair: W (the smaller signed-rank sum),
Z (its normal approximation, tie-corrected, no continuity correction: negative, as SPSS reports
it), p from that Z, Holm's p, and the effect size r = Z/√N with N the number of pairs.

Measures: task time from the results CSV, and from questionnaire CSVs joined by `trial_id`:
- NASA-TLX: `tlx_mental, tlx_physical, tlx_temporal, tlx_performance, tlx_effort, tlx_frustration`
  (0-100) give `tlx_raw` (their mean); with the 15 pairwise-comparison tallies `tlx_w_<same
  names>` (summing to 15) also `tlx_weighted` (Σ weight × rating / 15).
- SART (3-D): `sart_demand, sart_supply, sart_understanding` give `sart` = U − (D − S).
- SSQ (Kennedy et al. 1993): `ssq_1`..`ssq_16` (0 none .. 3 severe) give `ssq_nausea` (×9.54),
  `ssq_oculomotor` (×7.58), `ssq_disorientation` (×13.92) and `ssq_total` (×3.74).
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import math
import pathlib
import statistics

import numpy as np
from scipy import stats

TLX_SCALES = ("mental", "physical", "temporal", "performance", "effort", "frustration")
SART_COLUMNS = ("sart_demand", "sart_supply", "sart_understanding")
# SSQ items (1-based) of each subscale (Kennedy, Lane, Berbaum & Lilienthal 1993, table 1).
SSQ_NAUSEA = (1, 6, 7, 8, 9, 15, 16)
SSQ_OCULOMOTOR = (1, 2, 3, 4, 5, 9, 11)
SSQ_DISORIENTATION = (5, 8, 10, 11, 12, 13, 14)


@dataclasses.dataclass(frozen=True)
class ConditionSummary:
    condition: str
    n: int
    mean_s: float  # the measure's mean (seconds for task time)
    sd_s: float | None
    median_s: float


@dataclasses.dataclass(frozen=True)
class PairTest:
    a: str
    b: str
    n: int  # participants with both
    statistic: float  # W: the smaller of the signed-rank sums
    z: float
    p: float  # from z (normal approximation)
    p_holm: float
    r: float  # z / sqrt(n)


@dataclasses.dataclass(frozen=True)
class MeasureSummary:
    measure: str
    conditions: list[ConditionSummary]
    tests: list[PairTest]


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


def wilcoxon_z(x: list[float], y: list[float]) -> tuple[float, float, float]:
    """(W, Z, p) of the paired signed-rank test: zero differences dropped (Wilcoxon's), average
    ranks for ties with the variance corrected for them, no continuity correction."""
    d = np.asarray(x, float) - np.asarray(y, float)
    d = d[d != 0]
    n = len(d)
    if n == 0:
        return 0.0, 0.0, 1.0
    ranks = stats.rankdata(np.abs(d))
    w_plus, w_minus = float(ranks[d > 0].sum()), float(ranks[d < 0].sum())
    w = min(w_plus, w_minus)
    _, counts = np.unique(ranks, return_counts=True)
    variance = n * (n + 1) * (2 * n + 1) / 24 - float((counts ** 3 - counts).sum()) / 48
    z = (w - n * (n + 1) / 4) / math.sqrt(variance) if variance > 0 else 0.0
    return w, z, float(2 * stats.norm.sf(abs(z)))


def _completed_trials(path: pathlib.Path) -> dict[str, tuple[str, str, dict[str, str]]]:
    """{trial_id: (participant, condition, row)} of completed non-practice trials (the last run of a redone one)."""
    trials: dict[str, tuple[str, str, dict[str, str]]] = {}
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            if row.get("status") != "completed" or row.get("practice") == "True":
                continue
            trials[row.get("trial_id") or f"{row['participant']}-{row['condition']}"] = (row["participant"], row["condition"], row)
    return trials


def read_task_times(path: pathlib.Path) -> dict[str, dict[str, float]]:
    """{condition: {participant: task time s}} of completed trials (a repeated trial: its last run)."""
    times: dict[str, dict[str, float]] = {}
    for participant, condition, row in _completed_trials(path).values():
        if row.get("task_time_s"):
            times.setdefault(condition, {})[participant] = float(row["task_time_s"])
    return times


def questionnaire_scores(row: dict[str, str]) -> dict[str, float]:
    """The scores one questionnaire row gives (see the module docstring); columns it lacks give none."""
    def num(key: str) -> float:
        try:
            return float(row[key])
        except (KeyError, ValueError):
            raise ValueError(f"trial {row.get('trial_id')}: {key} is {row.get(key)!r}, not a number") from None

    scores: dict[str, float] = {}
    if all(f"tlx_{s}" in row for s in TLX_SCALES):
        ratings = [num(f"tlx_{s}") for s in TLX_SCALES]
        scores["tlx_raw"] = statistics.fmean(ratings)
        if all(f"tlx_w_{s}" in row for s in TLX_SCALES):
            weights = [num(f"tlx_w_{s}") for s in TLX_SCALES]
            if sum(weights) != 15:
                raise ValueError(f"trial {row.get('trial_id')}: NASA-TLX weights sum to {sum(weights)}, not 15")
            scores["tlx_weighted"] = sum(w * r for w, r in zip(weights, ratings)) / 15
    if all(c in row for c in SART_COLUMNS):
        demand, supply, understanding = (num(c) for c in SART_COLUMNS)
        scores["sart"] = understanding - (demand - supply)
    if all(f"ssq_{i}" in row for i in range(1, 17)):
        items = {i: num(f"ssq_{i}") for i in range(1, 17)}
        if any(not 0 <= v <= 3 for v in items.values()):
            raise ValueError(f"trial {row.get('trial_id')}: SSQ items are rated 0 (none) to 3 (severe)")
        n, o, d = (sum(items[i] for i in scale) for scale in (SSQ_NAUSEA, SSQ_OCULOMOTOR, SSQ_DISORIENTATION))
        scores.update(ssq_nausea=n * 9.54, ssq_oculomotor=o * 7.58, ssq_disorientation=d * 13.92, ssq_total=(n + o + d) * 3.74)
    return scores


def read_questionnaires(results: pathlib.Path, paths: list[pathlib.Path]) -> dict[str, dict[str, dict[str, float]]]:
    """{measure: {condition: {participant: score}}} from questionnaire CSVs joined to the results by `trial_id`."""
    trials = _completed_trials(results)
    measures: dict[str, dict[str, dict[str, float]]] = {}
    for path in paths:
        with open(path, newline="") as f:
            reader = csv.DictReader(f)
            if "trial_id" not in (reader.fieldnames or []):
                raise ValueError(f"{path} has no trial_id column to join on")
            for row in reader:
                trial = trials.get(row["trial_id"])
                if trial is None:
                    continue  # an aborted or practice trial, or one not in these results
                participant, condition, _ = trial
                for measure, score in questionnaire_scores(row).items():
                    measures.setdefault(measure, {}).setdefault(condition, {})[participant] = score
    return measures


def summarise_measure(measure: str, values: dict[str, dict[str, float]]) -> MeasureSummary:
    summaries = [
        ConditionSummary(c, len(v), statistics.fmean(v.values()),
                         statistics.stdev(v.values()) if len(v) >= 2 else None, statistics.median(v.values()))
        for c, v in sorted(values.items())
    ]
    raw: list[tuple[str, str, int, float, float, float]] = []
    for a, b in itertools.combinations(sorted(values), 2):
        both = sorted(set(values[a]) & set(values[b]))
        if len(both) < 2:
            continue
        w, z, p = wilcoxon_z([values[a][q] for q in both], [values[b][q] for q in both])
        raw.append((a, b, len(both), w, z, p))
    adjusted = holm([r[5] for r in raw])
    return MeasureSummary(measure, summaries, [
        PairTest(a, b, n, w, z, p, q, z / math.sqrt(n)) for (a, b, n, w, z, p), q in zip(raw, adjusted)])


def summarise(path: pathlib.Path, questionnaires: list[pathlib.Path] = ()) -> list[MeasureSummary]:
    """Task time and every questionnaire measure, each with its own Holm family."""
    measures = [summarise_measure("task_time_s", read_task_times(path))]
    for measure, values in read_questionnaires(path, list(questionnaires)).items():
        measures.append(summarise_measure(measure, values))
    return measures
