"""triage.json and its parts: a rerun over the same folder skips what is scored, a different fingerprint rescoring
everything, a run killed mid-way resumes where it stopped, and an interrupted write leaves no half file."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from dataclasses import dataclass, field
from pathlib import Path

import pytest

import goalflow_core.triage.store as store_module
from goalflow_core.batch import LocalPool
from goalflow_core.data.fileio import atomic_write
from goalflow_core.errors import OutputError
from goalflow_core.triage import FailureCause, TriageStore, load_triage, run_triage
from goalflow_core.triage.store import PARTS_FOLDER, TRIAGE_JSON
from tests.triage.fixtures import fast_job, outcome, record

REPO = Path(__file__).resolve().parents[2]


@dataclass
class CountingBackend:
    """The in-process backend, remembering what it was asked to run; `stop_after` outcomes raise Ctrl-C."""

    stop_after: int | None = None
    sent: list[str] = field(default_factory=list)
    name: str = "counting"

    def run(self, setup, items, chunk_size=None):
        self.sent.extend(items)
        for i, outcome_ in enumerate(LocalPool(1).run(setup, items, chunk_size), 1):
            yield outcome_
            if i == self.stop_after:
                raise KeyboardInterrupt


@pytest.fixture(scope="module")
def first_run(triage_data, tmp_path_factory):
    out = tmp_path_factory.mktemp("triage_out")
    tokens = triage_data.open().tokens()
    backend = CountingBackend()
    summary = run_triage(fast_job(triage_data), tokens + ["no_such_token"], out, backend)
    return out, tokens, summary, backend


def test_first_run_scores_every_scene_and_reports_the_bad_one(first_run):
    out, tokens, summary, backend = first_run
    assert len(tokens) == 4 and backend.sent == [*tokens, "no_such_token"]
    assert summary.scored == 4 and summary.reused == 0
    assert [f.token for f in summary.failed] == ["no_such_token"] and "SceneNotFound" in summary.failed[0].error
    results = load_triage(out)
    assert sorted(r.token for r in results.records) == sorted(tokens)
    assert {r.fingerprint for r in results.records} == {results.fingerprint}
    assert [f.token for f in results.failed] == ["no_such_token"]
    assert (out / "triage.md").is_file() and (out / "pdms_histogram.png").is_file()
    assert not list((out / PARTS_FOLDER).iterdir())  # merged into triage.json
    for r in results.records:
        assert r.plan.goal_source == "predicted" and r.command == "STRAIGHT" and 0.0 <= r.plan.pdms <= 1.0
        assert r.plan.cause is not FailureCause.NONE or r.plan.first_failure is None


def test_rerun_skips_scored_scenes_and_retries_failed_ones(first_run, triage_data, tmp_path):
    out, tokens, summary, _ = first_run
    again = tmp_path / "out"
    shutil.copytree(out, again)
    backend = CountingBackend()
    second = run_triage(fast_job(triage_data), tokens + ["no_such_token"], again, backend)
    assert backend.sent == ["no_such_token"]
    assert second.scored == 0 and second.reused == 4
    before, after = load_triage(out), load_triage(again)
    assert before.fingerprint == after.fingerprint
    assert [r.to_dict() for r in before.records] == [r.to_dict() for r in after.records]


def test_another_fingerprint_rescoring_every_scene(first_run, triage_data, tmp_path):
    out, tokens, _, _ = first_run
    again = tmp_path / "out"
    shutil.copytree(out, again)
    job = fast_job(triage_data, seed=1)
    assert job.fingerprint() != load_triage(out).fingerprint
    backend = CountingBackend()
    summary = run_triage(job, tokens[:2], again, backend)  # two scenes are enough to see nothing reused
    assert backend.sent == tokens[:2] and summary.reused == 0
    results = load_triage(again)
    assert results.fingerprint == job.fingerprint()
    assert [r.fingerprint for r in results.records] == [job.fingerprint()] * 2


def test_a_run_killed_midway_resumes_where_it_stopped(first_run, triage_data, tmp_path):
    _, tokens, _, _ = first_run
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        run_triage(fast_job(triage_data), tokens, out, CountingBackend(stop_after=2))
    assert not (out / TRIAGE_JSON).exists()
    store = TriageStore(out, fast_job(triage_data).fingerprint())
    assert sorted(store.scored()) == sorted(tokens[:2])  # both finished scenes were kept in a part
    backend = CountingBackend()
    summary = run_triage(fast_job(triage_data), tokens, out, backend)
    assert backend.sent == tokens[2:] and summary.reused == 2
    reference = {r.token: r for r in load_triage(first_run[0]).records}
    resumed = load_triage(out).records
    assert len(resumed) == 4 and all(r.same_result(reference[r.token]) for r in resumed)


KILLED_WRITER = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    from goalflow_core.triage import TriageStore
    from tests.triage.fixtures import outcome, record

    def killed_before_rename(src, dst):  # the temp is complete, the rename never happens
        os.kill(os.getpid(), signal.SIGKILL)

    store = TriageStore(Path(sys.argv[1]), "f" * 16)
    store.prepare()
    os.replace = killed_before_rename
    store.append([record("t_killed", outcome(1.0))])
""")


def test_an_interrupted_part_write_leaves_no_half_file(tmp_path):
    store = TriageStore(tmp_path, "f" * 16)
    store.prepare()
    store.append([record("t_kept", outcome(0.5))])
    done = subprocess.run([sys.executable, "-c", KILLED_WRITER, str(tmp_path)], cwd=REPO,
                          env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True)
    assert done.returncode == -9, done.stderr
    parts = tmp_path / PARTS_FOLDER
    assert len(list(parts.glob("part-*.jsonl"))) == 1  # only the finished one
    assert len(list(parts.glob(".part-*.tmp"))) == 1  # the killed writer's temp, under no final name
    assert sorted(store.scored()) == ["t_kept"]
    store.prepare()  # the next run removes a dead writer's temp
    assert not list(parts.glob(".*.tmp"))


def test_an_interrupted_merge_keeps_the_previous_triage_json(tmp_path, monkeypatch):
    store = TriageStore(tmp_path, "f" * 16)
    store.prepare()
    store.append([record("t_a", outcome(0.5))])
    store.finish(["t_a"], {"split": "mini"})
    store.append([record("t_b", outcome(0.0, FailureCause.COLLISION, "nc", 3, nc=0.0))])

    def full_disk(handle):
        handle.write(b'{"format": "goalflow-triage", "scen')
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store_module, "atomic_write_bytes",
                        lambda path, data, sync=False: atomic_write(path, full_disk))
    with pytest.raises(OutputError, match="no space left"):
        store.finish(["t_a", "t_b"], {"split": "mini"})
    kept = json.loads((tmp_path / TRIAGE_JSON).read_text())
    assert [s["token"] for s in kept["scenes"]] == ["t_a"]
    assert not list(tmp_path.glob(".*.tmp"))
    assert sorted(store.scored()) == ["t_a", "t_b"]  # the part was not dropped: the next finish merges it
