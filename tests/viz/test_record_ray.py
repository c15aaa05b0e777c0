"""`record --ray auto`: two Ray actors write the same recordings as the local backend (same scenes, parameters,
samples and scores; only the recording ids differ), each file whole in the output folder."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from goalflow_viz.data_source import DataSpec, open_dataset
from goalflow_viz.recording import paths
from tests.data_fixtures import build_small_split
from tests.viz.scene_fixture import Recording, run_cli

pytest.importorskip("ray", reason="Ray is the optional cluster extra: pip install -e .[cluster]")
FAST = ("--samples", "4", "--steps", "1")
HANG_GUARD_S = 300  # a hang fails the test instead of stalling the suite; not a timing assertion


def test_record_on_ray_writes_the_same_recordings_as_the_local_backend(tmp_path, monkeypatch, capsys):
    info = build_small_split(tmp_path / "split", num_logs=2, frames_per_log=28)
    tokens = open_dataset(DataSpec(info.data_root, info.maps_root, info.split)).dataset.tokens()[:2]
    flags = ["--data-root", str(info.data_root), "--maps-root", str(info.maps_root), "--split", info.split, *FAST]
    code, stdout, _ = run_cli(monkeypatch, capsys, "record", *tokens, *flags, "--out", str(tmp_path / "local"))
    assert code == 0, stdout
    done = subprocess.run([sys.executable, "-m", "goalflow_viz", "record", *tokens, *flags, "--ray", "auto",
                           "--workers", "2", "--out", str(tmp_path / "ray")], capture_output=True, text=True,
                          timeout=HANG_GUARD_S)
    assert done.returncode == 0, done.stderr
    assert "wrote 2/2 recordings" in done.stdout and "Traceback" not in done.stderr
    assert sorted(p.name for p in (tmp_path / "ray").iterdir()) == sorted(f"{t}.rrd" for t in tokens)
    for token in tokens:
        local, ray = Recording(tmp_path / "local" / f"{token}.rrd"), Recording(tmp_path / "ray" / f"{token}.rrd")
        assert ray.entity_paths == local.entity_paths
        assert ray.properties() == local.properties() and ray.properties()["token"] == token
        for entity, column in ((paths.PLAN_SAMPLES, "LineStrips3D:strips"), (paths.PLAN_OUTPUT, "LineStrips3D:strips")):
            np.testing.assert_array_equal(np.array(ray.last(entity, column)), np.array(local.last(entity, column)))
