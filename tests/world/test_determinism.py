"""One seed, one dataset: two runs write byte-identical logs and sensor blobs and the same map content."""

from __future__ import annotations

from pathlib import Path

import pytest

from goalflow_core.data.gpkg import gpkg_feature_tables, open_gpkg, read_gpkg_layer
from goalflow_core.world.generate import generate_dataset
from tests.world.conftest import small_config


def _files(root: Path, folder: str) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted((root / folder).rglob("*")) if p.is_file()}


def _map_content(root: Path) -> dict[str, tuple]:
    conn = open_gpkg(next((root / "maps").rglob("map.gpkg")))
    try:
        out = {}
        for name in sorted(gpkg_feature_tables(conn)):
            layer = read_gpkg_layer(conn, name)
            out[name] = (layer.fids, [g.wkb for g in layer.geometries], layer.attributes)
        return out
    finally:
        conn.close()


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    config = small_config(frames_per_log=3, image_width=160)
    roots = [tmp_path_factory.mktemp(f"run{i}") for i in range(3)]
    generate_dataset(roots[0], config)
    generate_dataset(roots[1], config)
    generate_dataset(roots[2], small_config(frames_per_log=3, image_width=160, seed=1))
    return roots[0], roots[1], roots[2]


def test_same_seed_gives_identical_pickles_and_sensor_files(two_runs: tuple[Path, Path, Path]) -> None:
    a, b, _ = two_runs
    logs_a, logs_b = _files(a, "navsim_logs"), _files(b, "navsim_logs")
    assert len(logs_a) == 1 and logs_a == logs_b
    blobs_a, blobs_b = _files(a, "sensor_blobs"), _files(b, "sensor_blobs")
    assert len(blobs_a) == 3 * 9 and blobs_a == blobs_b
    # The GPKG stores a write time in gpkg_contents.last_change, so compare what it holds instead of its bytes.
    assert _map_content(a) == _map_content(b)
    assert (a / "maps" / "nuplan-maps-v1.0.json").read_bytes() == (b / "maps" / "nuplan-maps-v1.0.json").read_bytes()


def test_another_seed_gives_another_dataset(two_runs: tuple[Path, Path, Path]) -> None:
    a, _, c = two_runs
    assert set(_files(a, "navsim_logs")) != set(_files(c, "navsim_logs"))  # log names depend on the seed
    assert _map_content(a) != _map_content(c)
