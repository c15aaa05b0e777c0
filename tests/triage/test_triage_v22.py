"""`goalflow-viz triage --metrics-version v2.2 | both` on the small real-format split (2 scenes: the first of its
log, without a frame 0.5 s earlier, and the next, whose predecessor is planned for EC): v2.2 causes and
sub-metrics in triage.json, the v1.1 score beside them, the version in triage.md and the summary lines, and a
store that keeps the versions apart (a v1.1 record is never reused by a v2.2 run)."""

from __future__ import annotations

import dataclasses
import math

from goalflow_core.metrics.pdm import MetricsConfig
from goalflow_core.triage import FailureCause, PlannerSpec, TriageJob, TriageStore, load_triage
from goalflow_core.triage.causes import V22_CAUSE_ORDER
from tests.triage.fixtures import fast_job, outcome, record
from tests.viz.scene_fixture import run_cli

FAST = ("--samples", "8", "--steps", "1")


def _flags(data) -> list[str]:
    return ["--data-root", str(data.data_root), "--maps-root", str(data.maps_root), "--split", data.split]


CLI_PLAN = PlannerSpec(plan_changes=(("samples", 8), ("steps", 1)))  # what the FAST flags make (cmd_triage)


def test_both_versions_triage_scores_v22_causes_with_v11_beside_and_ec_where_a_previous_frame_exists(
        triage_data, tmp_path, monkeypatch, capsys):
    tokens = triage_data.open().tokens()[:2]
    out = tmp_path / "out"
    v11_print = TriageJob(triage_data, CLI_PLAN).fingerprint()  # a v1.1 triage of the same flags
    both_print = TriageJob(triage_data, CLI_PLAN, metrics=MetricsConfig(version="v2.2"),
                           other_metrics=MetricsConfig()).fingerprint()
    v11 = TriageStore(out, v11_print)  # OUT already holds v1.1 records of both scenes
    v11.prepare()
    v11.append([dataclasses.replace(record(t, outcome(1.0)), fingerprint=v11_print) for t in tokens])
    v11.finish(tokens, {"metrics": "v1.1, lqr_bicycle"})
    assert sorted(TriageStore(out, v11_print).scored()) == sorted(tokens)
    code, stdout, stderr = run_cli(monkeypatch, capsys, "triage", *_flags(triage_data), *FAST, "--limit", "2",
                                   "--worst", "1", "--metrics-version", "both", "--out", str(out))
    assert code == 0, stdout + stderr
    assert "(2 scored now, 0 reused, 0 failed)" in stdout  # the v1.1 records were not reused
    results = load_triage(out)
    by_token = {r.token: r for r in results.records}
    assert sorted(by_token) == sorted(tokens)
    assert results.fingerprint == both_print and {r.fingerprint for r in results.records} == {both_print}
    assert not TriageStore(out, v11_print).scored()
    dataset = triage_data.open()
    for token, r in by_token.items():
        assert r.plan.version == "v2.2" and r.other_version is not None and r.other_version.version == "v1.1"
        assert r.cause in V22_CAUSE_ORDER and r.other_version.cause is not FailureCause.RED_LIGHT
        assert r.plan.why_failed.endswith("]") and "EPDMS v2.2" in r.plan.why_failed
        assert "PDMS v1.1" in r.other_version.why_failed
        assert not math.isnan(r.plan.lk) and not math.isnan(r.plan.hc) and not math.isnan(r.plan.tlc)
        previous = dataset.previous_token(token)
        assert r.previous_token == (previous or "")
        assert math.isnan(r.plan.ec) is (previous is None)  # EC only against a planned previous frame
        assert math.isnan(r.other_version.ec)  # v1.1 has no EC
    assert any(r.previous_token for r in results.records) and not all(r.previous_token for r in results.records)
    assert results.run["versions"] == "v2.2 + v1.1" and results.run["metrics"] == "both, lqr_bicycle"

    text = (out / "triage.md").read_text()
    assert "Scored with NAVSIM v2.2 (EPDMS), and each scene's same plan under v1.1 too" in text
    assert "EC against the previous frame's plan in 1 of 2 scenes" in text
    assert "## v1.1 vs v2.2: scenes whose verdict changes" in text and "| red light (TLC) |" in text
    assert "causes (v2.2): at-fault collision" in stdout and "verdict changes v1.1 -> v2.2: " in stdout
    assert "scored with v2.2 + v1.1 (EC: each scene's previous frame planned too)" in stderr
    worst = sorted((out / "worst").glob("*/*.rrd"))
    assert worst and all(p.parent.name in {c.value for c in V22_CAUSE_ORDER} for p in worst)


def test_the_fingerprint_keeps_versions_and_ec_apart(triage_data):
    job = fast_job(triage_data)
    v22 = dataclasses.replace(job, metrics=MetricsConfig(version="v2.2"))
    prints = {
        "v1.1": job.fingerprint(),
        "v2.2": v22.fingerprint(),
        "v2.2 without EC": dataclasses.replace(v22, extended_comfort=False).fingerprint(),
        "both": dataclasses.replace(v22, other_metrics=MetricsConfig()).fingerprint(),
    }
    assert len(set(prints.values())) == len(prints), prints
    assert dataclasses.replace(job, extended_comfort=False).fingerprint() == prints["v1.1"]  # v1.x has no EC
