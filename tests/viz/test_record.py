"""`goalflow-viz record`: one finished .rrd per scene of a small real split; a corrupted scene is reported and
skipped without aborting the batch."""

from __future__ import annotations

import numpy as np
import pytest

from goalflow_viz.data_source import DataSpec, open_dataset
from goalflow_viz.recording import paths
from tests.data_fixtures import build_small_split
from tests.viz.scene_fixture import Recording, run_cli


@pytest.fixture(scope="module")
def split_with_a_corrupt_scene(tmp_path_factory):
    info = build_small_split(tmp_path_factory.mktemp("record_split"), num_logs=4)
    dataset = open_dataset(DataSpec(info.data_root, info.maps_root, info.split)).dataset
    tokens = dataset.tokens()
    assert len(tokens) == 3
    bad = tokens[1]
    jpeg = dataset.load_scene(bad).current_frame.cameras["CAM_F0"].image_path
    jpeg.write_bytes(b"\xff\xd8 this is not a JPEG any more")
    return info, tokens, bad



def test_record_all_writes_one_file_per_scene_and_skips_the_corrupt_one(
    monkeypatch, capsys, split_with_a_corrupt_scene, tmp_path
):
    info, tokens, bad = split_with_a_corrupt_scene
    out = tmp_path / "recordings"
    code, stdout, stderr = run_cli(
        monkeypatch, capsys, "record", "--all", "--data-root", str(info.data_root), "--maps-root",
        str(info.maps_root), "--split", info.split, "--out", str(out), "--samples", "8", "--steps", "1",
        "--no-metrics", "--no-denoise-steps",
    )
    assert code == 1  # the batch finished but one scene failed
    written = sorted(p.name for p in out.glob("*.rrd"))
    assert written == sorted(f"{t}.rrd" for t in tokens if t != bad)
    assert not list(out.glob(".*.tmp"))
    assert "wrote 2/3 recordings" in stdout
    assert f"{bad}: CorruptLogError" in stdout and "could not be decoded" in stdout
    assert f"skipped {bad}" in stderr
    for token in tokens:
        if token == bad:
            continue
        rec = Recording(out / f"{token}.rrd")
        assert rec.properties()["token"] == token
        assert np.array(rec.last(paths.PLAN_SAMPLES, "LineStrips3D:strips")).shape == (8, 8, 3)
        assert paths.PLAN_DENOISE not in rec.entity_paths  # --no-denoise-steps


def test_record_tokens_and_bad_selection(monkeypatch, capsys, split_with_a_corrupt_scene, tmp_path):
    info, tokens, _ = split_with_a_corrupt_scene
    common = ["--data-root", str(info.data_root), "--maps-root", str(info.maps_root), "--split", info.split,
              "--out", str(tmp_path)]
    code, stdout, _ = run_cli(monkeypatch, capsys, "record", tokens[0], *common, "--samples", "4", "--steps", "1",
                              "--no-metrics")
    assert code == 0 and (tmp_path / f"{tokens[0]}.rrd").is_file() and "wrote 1/1 recordings" in stdout
    code, _, err = run_cli(monkeypatch, capsys, "record", tokens[0], "--all", *common)
    assert code == 9
    assert err.strip() == "error: give exactly one of TOKENS..., --filter YAML or --all (got TOKENS, --all)"


def test_record_filter_yaml_selects_its_tokens(monkeypatch, capsys, split_with_a_corrupt_scene, tmp_path):
    info, tokens, _ = split_with_a_corrupt_scene
    yaml = tmp_path / "filter.yaml"
    yaml.write_text(f"tokens:\n  - {tokens[2]}\n")
    out = tmp_path / "rec"
    code, stdout, _ = run_cli(monkeypatch, capsys, "record", "--filter", str(yaml), "--data-root",
                              str(info.data_root), "--maps-root", str(info.maps_root), "--split", info.split,
                              "--out", str(out), "--samples", "4", "--steps", "1", "--no-metrics")
    assert code == 0, stdout
    assert [p.name for p in out.glob("*.rrd")] == [f"{tokens[2]}.rrd"]
