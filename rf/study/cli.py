"""`rf study summary RESULTS.csv` and `rf study plan STUDY.yaml` (who drives what, in which order)."""

from __future__ import annotations

import argparse
import pathlib
import sys


def summary(args: argparse.Namespace) -> int:
    from rf.study.summary import summarise

    path = pathlib.Path(args.results)
    if not path.is_file():
        print(f"rf study summary: no results file at {path}", file=sys.stderr)
        return 2
    questionnaires = [pathlib.Path(q) for q in args.questionnaire]
    missing = [q for q in questionnaires if not q.is_file()]
    if missing:
        print(f"rf study summary: no questionnaire file at {missing[0]}", file=sys.stderr)
        return 2
    try:
        measures = summarise(path, questionnaires)
    except (KeyError, ValueError) as exc:
        print(f"rf study summary: {path} or a questionnaire is not a study CSV: {exc}", file=sys.stderr)
        return 2
    for m in measures:
        unit = " (completed trials, seconds)" if m.measure == "task_time_s" else ""
        print(f"{m.measure} per condition{unit}")
        print(f"  {'condition':<10} {'n':>3} {'mean':>8} {'sd':>8} {'median':>8}")
        for c in m.conditions:
            sd = f"{c.sd_s:8.2f}" if c.sd_s is not None else f"{'-':>8}"
            print(f"  {c.condition:<10} {c.n:>3} {c.mean_s:8.2f} {sd} {c.median_s:8.2f}")
        if not m.tests:
            print("  Wilcoxon signed-rank tests need at least 2 participants with both conditions")
            continue
        print("  Wilcoxon signed-rank tests (paired by participant), Holm-corrected; r = Z/sqrt(N)")
        for t in m.tests:
            print(f"  {t.a} vs {t.b}: N={t.n} W={t.statistic:.1f} Z={t.z:.3f} p={t.p:.4f} "
                  f"p_holm={t.p_holm:.4f} r={t.r:.3f}")
    return 0


def plan(args: argparse.Namespace) -> int:
    from rf.study.assignment import assign
    from rf.study.design import StudyError, load_study

    try:
        design = load_study(args.study)
    except StudyError as exc:
        print(f"rf study plan: {exc}", file=sys.stderr)
        return 2
    for session in assign(design.participants, list(design.conditions), design.routes):
        print(f"P{session[0].participant:02d}: " + "  ".join(f"{t.condition}/{t.route}" for t in session))
    return 0


def register(sub: "argparse._SubParsersAction[argparse.ArgumentParser]") -> None:
    """Add `rf study` to the `rf` parser."""
    p = sub.add_parser("study", help="plan a user study and summarise its results")
    ssub = p.add_subparsers(dest="study_command", required=True, metavar="ACTION")
    s = ssub.add_parser("summary", help="per condition and measure: Wilcoxon W, Z, p (Holm) and r from a results "
                        "CSV, with questionnaires (NASA-TLX, SART, SSQ) joined by trial_id")
    s.add_argument("results")
    s.add_argument("--questionnaire", action="append", default=[], metavar="CSV",
                   help="a questionnaire CSV with a trial_id column (repeatable); see rf.study.summary for its columns")
    s.set_defaults(func=summary)
    pl = ssub.add_parser("plan", help="print each participant's conditions and routes in order")
    pl.add_argument("study")
    pl.set_defaults(func=plan)
