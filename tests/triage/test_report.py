"""The report of hand-built records: counts per cause and command, the histogram picture, the worst scenes per cause
(with links to their recordings) and the A/B regression ranking."""

from __future__ import annotations

import cv2
import numpy as np

from goalflow_core.triage import FailureCause, TriageResults, worst_recording_path, write_report
from goalflow_core.triage.ranking import (
    cause_counts,
    command_cause_counts,
    pdms_histogram,
    rank_records,
    regressions,
    worst_per_cause,
)
from tests.triage.fixtures import outcome, record

C, OFF, P, N = FailureCause.COLLISION, FailureCause.OFF_ROAD, FailureCause.PROGRESS, FailureCause.NONE


def scenes():
    return [
        record("t_coll_late", outcome(0.0, C, "nc", 35, nc=0.0)),
        record("t_coll_early", outcome(0.0, C, "nc", 3, nc=0.0), command="LEFT"),
        record("t_coll_half", outcome(0.45, C, "nc", 10, nc=0.5)),
        record("t_offroad", outcome(0.0, OFF, "dac", 20, dac=0.0), command="RIGHT"),
        record("t_slow", outcome(0.7, P, ep=0.3), command="LEFT"),
        record("t_pass", outcome(1.0, N)),
        record("t_pass_b", outcome(0.95, N, ep=0.9)),
    ]


def test_counts_per_cause_and_command():
    records = scenes()
    counts = cause_counts(records)
    assert (counts[C], counts[OFF], counts[P], counts[N], counts[FailureCause.TTC]) == (3, 1, 1, 2, 0)
    by_command = command_cause_counts(records)
    assert list(by_command) == ["LEFT", "STRAIGHT", "RIGHT"]
    assert by_command["LEFT"][C] == 1 and by_command["LEFT"][P] == 1 and sum(by_command["LEFT"].values()) == 2
    assert by_command["STRAIGHT"][C] == 2 and by_command["STRAIGHT"][N] == 2
    assert by_command["RIGHT"][OFF] == 1


def test_worst_scenes_per_cause_are_ranked_and_limited():
    worst = worst_per_cause(scenes(), 2)
    assert list(worst) == [C, OFF, P]  # causes that occur, passes left out
    assert [r.token for r in worst[C]] == ["t_coll_early", "t_coll_late"]  # PDMS 0 both: the earlier failure first
    assert [r.token for r in rank_records(scenes())][:3] == ["t_coll_early", "t_offroad", "t_coll_late"]


def test_histogram_counts_bins_with_one_in_the_last():
    counts = pdms_histogram([0.0, 0.0, 0.05, 0.45, 0.72, 0.95, 1.0])
    assert counts.tolist() == [3, 0, 0, 0, 1, 0, 0, 1, 0, 2]


def test_report_files(tmp_path):
    results = TriageResults("f" * 16, {"split": "mini", "checkpoint": "demo"}, tuple(rank_records(scenes())))
    recorded = worst_recording_path(tmp_path, C, "t_coll_early")
    recorded.parent.mkdir(parents=True)
    recorded.write_bytes(b"rrd")
    md_path, png_path = write_report(tmp_path, results, worst=2)
    image = cv2.imread(str(png_path))
    assert image is not None and image.shape[2] == 3 and image.shape[0] > 100
    assert not list(tmp_path.glob(".*.tmp"))
    text = md_path.read_text()
    assert "![PDMS histogram](pdms_histogram.png)" in text
    assert "| at-fault collision | 3 | 43% |" in text and "| off-road | 1 | 14% |" in text
    assert "| LEFT | 2 | 1 | 0 | 0 | 0 | 0 | 1 | 0 |" in text
    collision_section = text.split("### at-fault collision")[1].split("###")[0]
    rows = [line for line in collision_section.splitlines() if line.startswith("| 1 ") or line.startswith("| 2 ")]
    assert "`t_coll_early`" in rows[0] and "[rrd](worst/collision/t_coll_early.rrd)" in rows[0]
    assert "`t_coll_late`" in rows[1] and "rrd" not in rows[1].split("|")[-2]
    assert "t_coll_half" not in collision_section  # only the worst 2
    assert "A/B" not in text


def test_regression_ranking(tmp_path):
    same = outcome(0.9, N, ep=0.8)
    records = [
        record("t_same", same, compare=same),
        record("t_small", outcome(0.9, N, ep=0.8), compare=outcome(0.8, P, ep=0.4)),
        record("t_big", outcome(1.0, N), compare=outcome(0.0, C, "nc", 12, nc=0.0)),
        record("t_better", outcome(0.2, C, "nc", 5, nc=0.5), compare=outcome(0.9, N, ep=0.8)),
    ]
    found = regressions(records)
    assert [r.record.token for r in found] == ["t_big", "t_small"]
    assert found[0].drops["pdms"] == 1.0 and found[0].drops["nc"] == 1.0 and found[0].drops["ep"] == 0.0
    assert np.isclose(found[1].drops["ep"], 0.4) and np.isclose(found[1].pdms_drop, 0.1)
    results = TriageResults("f" * 16, {"label_a": "ckpt-A", "label_b": "ckpt-B"}, tuple(rank_records(records)))
    assert [r.token for r in results.records][:2] == ["t_big", "t_small"]
    text = write_report(tmp_path, results)[0].read_text()
    assert "## A/B: where B (ckpt-B) is worse than A (ckpt-A)" in text
    assert "B scored below A on **2** of 4 scenes" in text
    assert "| 1 / 1 | 0 / 0 | 0 / 0 | 0 / 0 | 2 / 0 | 0 / 0 | 2 / 1 |" in text  # NC, DAC, DDC, TTC, EP, C, PDMS
    ranking = text.split("Largest regressions first")[1]
    assert ranking.index("`t_big`") < ranking.index("`t_small`") and "`t_better`" not in ranking
    assert "| 1 | `t_big` | STRAIGHT | 1.000 | 0.000 | +1.000 | 0 | 0 | 0 | 0 | 0 | +1.000 | at-fault collision |" \
        in ranking
