"""Both versions in one triage (issue 25): the scenes whose verdict changes between v1.1 and v2.2 and the v2.2
sub-metric responsible, in triage.md; a v2.2 report speaks v2.2 (its causes, EPDMS); `serve --triage` offers a v2.2
triage's causes and shows its sub-metrics. Hand-built records: pure."""

from __future__ import annotations

import dataclasses
import math

from goalflow_core.triage import FailureCause, TriageResults
from goalflow_core.triage.ranking import cause_counts, verdict_changes
from goalflow_core.triage.report import render_markdown
from goalflow_viz.interactive.triage_walk import cause_options, scene_line
from tests.triage.fixtures import outcome, record

C = FailureCause


def v22(pdms: float, cause: FailureCause = C.NONE, first: str | None = None, step: int = -1, **scores: float):
    values = {"tlc": 1.0, "lk": 1.0, "hc": 1.0, "ec": math.nan, **scores}
    return dataclasses.replace(outcome(pdms, cause, first, step), version="v2.2", **values)


def both(token: str, v1, v2, command: str = "STRAIGHT"):
    return dataclasses.replace(record(token, v2, command), other_version=v1)


RECORDS = (
    both("t_same", outcome(1.0), v22(1.0)),
    both("t_lane", outcome(0.9), v22(0.8, C.LANE_DEPARTURE, "lk", 24, lk=0.0)),  # pass -> fail: LK
    both("t_red", outcome(0.0, C.COLLISION, "nc", 30, nc=0.0),
         v22(0.0, C.RED_LIGHT, "tlc", 12, tlc=0.0, nc=0.0), "LEFT"),  # cause changed: TLC
    both("t_rescued", outcome(0.0, C.COLLISION, "nc", 5, nc=0.0), v22(1.0)),  # fail -> pass: NC
    both("t_comfort", outcome(0.8, C.COMFORT, "comfort", 3, comfort=0.0), v22(0.9)),  # fail -> pass: v1.1 C ~ HC
    both("t_both_nc", outcome(0.0, C.COLLISION, "nc", 9, nc=0.0), v22(0.0, C.COLLISION, "nc", 9, nc=0.0)),
)


def test_verdict_changes_name_the_kind_and_the_v22_sub_metric():
    changes = {c.record.token: (c.kind, c.metric) for c in verdict_changes(RECORDS)}
    assert changes == {"t_lane": ("pass -> fail", "lk"), "t_red": ("cause changed", "tlc"),
                       "t_rescued": ("fail -> pass", "nc"), "t_comfort": ("fail -> pass", "hc")}
    assert [c.record.token for c in verdict_changes(RECORDS)][:2] == ["t_red", "t_lane"]  # worst under v2.2 first
    assert verdict_changes([record("t_v1", outcome(0.0, C.COLLISION, "nc", 1))]) == []  # one version: nothing


def test_triage_md_of_a_both_versions_triage_lists_the_changed_scenes():
    results = TriageResults("f" * 16, {"metrics": "both, lqr_bicycle"}, RECORDS)
    text = render_markdown(results)
    assert "Scored with NAVSIM v2.2 (EPDMS), and each scene's same plan under v1.1 too" in text
    assert "Mean EPDMS" in text and "Cause (v2.2)" in text
    assert "| red light (TLC) | 1 |" in text and "| lane departure (LK) | 1 |" in text
    assert "| comfort |" not in text.split("## v1.1 vs v2.2")[0]  # v1.1's comfort is no v2.2 cause
    section = text.split("## v1.1 vs v2.2: scenes whose verdict changes")[1]
    assert "**4** of 6 scenes: pass -> fail 1, fail -> pass 2, cause changed 1" in section
    lines = {line.split("`")[1]: line for line in section.splitlines() if line.startswith("| ") and "`" in line}
    assert set(lines) == {"t_lane", "t_red", "t_rescued", "t_comfort"}
    assert "| pass -> fail | no failure | lane departure (LK) | LK 0 |" in lines["t_lane"]
    assert "| cause changed | at-fault collision | red light (TLC) | TLC 0 |" in lines["t_red"]
    assert "| fail -> pass | at-fault collision | no failure | NC 1 |" in lines["t_rescued"]
    assert "| fail -> pass | comfort | no failure | HC 1 |" in lines["t_comfort"]


def test_a_v1_report_keeps_its_causes_and_names_its_version():
    v1 = TriageResults("f" * 16, {}, tuple(dataclasses.replace(r, plan=r.other_version, other_version=None)
                                           for r in RECORDS))
    text = render_markdown(v1)
    assert "Scored with NAVSIM v1.1 (PDMS)." in text and "Mean PDMS" in text
    assert "red light" not in text and "| comfort | 1 |" in text and "verdict changes" not in text
    assert list(cause_counts(v1.records)) == [C.COLLISION, C.OFF_ROAD, C.WRONG_WAY, C.TTC, C.COMFORT, C.PROGRESS,
                                              C.NONE]


def test_serve_triage_offers_the_v22_causes_and_shows_the_v22_sub_metrics():
    results = TriageResults("f" * 16, {"metrics": "both, lqr_bicycle"}, RECORDS)
    assert cause_options(results) == ["collision", "red_light", "lane_departure", "none"]
    line = scene_line(RECORDS[1], 2, len(RECORDS))
    assert "cause **lane departure (LK)** (v2.2)" in line and "LK 0.000" in line and "EC n/a" in line
    assert "EPDMS 0.800" in line and "v1.1: cause no failure, PDMS 0.900 (verdict changes)" in line
    v1 = TriageResults("f" * 16, {}, (record("t", outcome(0.0, C.COMFORT, "comfort", 2)),))
    assert cause_options(v1) == ["comfort"]
    assert "C 1.000" in scene_line(v1.records[0], 1, 1) and "EPDMS" not in scene_line(v1.records[0], 1, 1)


def test_serve_triage_scores_the_page_as_the_triage_did_unless_told(monkeypatch, tmp_path):
    import goalflow_core.triage
    from goalflow_viz.cli.cmd_serve import ServeOptions, triage_start
    from goalflow_viz.cli.options import AnyScoringOptions, DataOptions, ModelOptions
    from goalflow_viz.interactive.servers import ServeConfig

    results = TriageResults("f" * 16, {"metrics": "both, lqr_bicycle"}, RECORDS)  # plan A scored under v2.2
    monkeypatch.setattr(goalflow_core.triage, "load_triage", lambda _folder: results)
    options = ServeOptions(None, DataOptions(), ModelOptions(), ServeConfig(), triage=tmp_path)
    assert triage_start(options, lambda _name: False).options.scoring.metrics_version == "v2.2"
    told = dataclasses.replace(options, scoring=AnyScoringOptions(metrics_version="v1.0"))
    assert triage_start(told, lambda name: name == "metrics_version").options.scoring.metrics_version == "v1.0"
