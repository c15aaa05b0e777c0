"""The Ray backend on a local Ray (num_cpus=2, one session for the module): a killed actor's chunk is retried once,
a bad item is reported and skipped, and the triage of a small split equals the local pool's, record for record."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from goalflow_core.batch import LocalPool, RayBackend, make_backend
from goalflow_core.triage import load_triage, run_triage
from tests.batch.workers import FakeSetup
from tests.triage.fixtures import build_triage_split, fast_job

ray = pytest.importorskip("ray", reason="Ray is the optional cluster extra: pip install -e .[cluster]")
REPO = Path(__file__).resolve().parents[2]
ITEMS = [f"t{i}" for i in range(6)]


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, object_store_memory=100 * 1024 * 1024,
             runtime_env={"env_vars": {"PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}})
    yield
    ray.shutdown()


def test_a_killed_actor_loses_only_its_chunk_which_is_retried_once(local_ray, tmp_path):
    setup = FakeSetup(fail=frozenset({"t0"}), die_once=frozenset({"t2"}), die_always=frozenset({"t5"}),
                      marker_dir=tmp_path)
    outcomes = {o.item: o for o in RayBackend(workers=2).run(setup, ITEMS, chunk_size=2)}
    assert set(outcomes) == set(ITEMS)
    assert outcomes["t0"].error == "ValueError: bad item t0"
    assert (tmp_path / "died-t2").is_file()  # the first attempt's actor did die
    assert outcomes["t2"].ok and outcomes["t2"].attempt == 2 and outcomes["t3"].ok and outcomes["t3"].attempt == 2
    assert outcomes["t1"].attempt == 1  # other chunks ran once
    assert outcomes["t5"].error.startswith("worker died twice running this chunk") and outcomes["t4"].attempt == 2
    assert ray.is_initialized()  # a Ray this process had started is left running


def test_triage_on_ray_equals_the_local_pool(local_ray, tmp_path):
    data = build_triage_split(tmp_path / "split")
    tokens = data.open().tokens()
    job = fast_job(data, compare=True, torch_threads=1)
    on_pool = run_triage(job, tokens, tmp_path / "pool", LocalPool(2), chunk_size=1)
    on_ray = run_triage(job, tokens, tmp_path / "ray", RayBackend(workers=2), chunk_size=1)
    assert on_pool.scored == on_ray.scored == len(tokens) == 4 and not on_ray.failed
    pool, cluster = load_triage(tmp_path / "pool"), load_triage(tmp_path / "ray")
    assert pool.fingerprint == cluster.fingerprint
    assert [r.token for r in pool.records] == [r.token for r in cluster.records]
    for a, b in zip(pool.records, cluster.records, strict=True):
        assert a.same_result(b), (a, b)
        assert a.compare is not None and a.compare.goal_source == "ground_truth"
    assert cluster.run["backend"] == "Ray (auto, 2 workers)"


def test_make_backend_names_ray():
    assert make_backend(2, "auto").name == "Ray (auto, 2 workers)"
