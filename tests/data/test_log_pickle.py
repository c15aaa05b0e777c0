"""Log pickles that numpy 1.x can read: no `numpy._core` names, loadable with `numpy._core` hidden from the importer.

NAVSIM pins numpy 1.x, which has no `numpy._core` package; numpy 2's stdlib pickles name it. The subprocess test
simulates numpy 1.x's importer inside numpy 2: numpy is imported first (numpy 2 *is* `numpy._core` inside), then,
only while the pickle is loaded, every `numpy._core*` module is taken out of `sys.modules` and a meta-path finder
raises ModuleNotFoundError for those names, so the unpickler's `find_class` (which imports the module it is given)
fails exactly as numpy 1.x would. A control pickle written by the stdlib pickler must fail there, proving the hiding
works.
"""

from __future__ import annotations

import pickle
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from goalflow_core.data.index import load_log_pickle
from goalflow_core.data.writer import (
    FrameRecord,
    LogWriter,
    default_camera_rig,
    deterministic_token,
    dumps_numpy_portable,
    write_log_pickle,
)

LOADER = textwrap.dedent('''
    import importlib.abc
    import pickle
    import sys

    import numpy
    import numpy.core.multiarray  # a real module in numpy 1.x, a shim in numpy 2 (imported before hiding)


    class HideNumpyCore(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name == "numpy._core" or name.startswith("numpy._core."):
                raise ModuleNotFoundError(f"No module named {name!r}", name=name)
            return None


    def load_without_numpy_core(data):
        names = [k for k in sys.modules if k == "numpy._core" or k.startswith("numpy._core.")]
        hidden = {k: sys.modules.pop(k) for k in names}
        finder = HideNumpyCore()
        sys.meta_path.insert(0, finder)
        try:
            return pickle.loads(data)
        finally:
            sys.meta_path.remove(finder)
            sys.modules.update(hidden)


    def same(a, b):
        if isinstance(a, numpy.ndarray) or isinstance(b, numpy.ndarray):
            return (type(a) is type(b) and a.dtype == b.dtype and a.shape == b.shape
                    and (a.tolist() == b.tolist() if a.dtype == object else bool(numpy.array_equal(a, b))))
        if isinstance(a, dict):
            return type(b) is dict and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
        if isinstance(a, (list, tuple)):
            return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        return type(a) is type(b) and a == b


    mode, path, reference = sys.argv[1:4]
    data = open(path, "rb").read()
    try:
        loaded = load_without_numpy_core(data)
    except ModuleNotFoundError as exc:
        print("MODULE_NOT_FOUND", exc.name)
        sys.exit(0)
    original = pickle.loads(open(reference, "rb").read())
    print("EQUAL" if same(loaded, original) else "DIFFERENT")
''')


def _frames() -> list[dict]:
    rng = np.random.default_rng(0)
    return [{
        "token": deterministic_token(f"f{i}"), "timestamp": 1_000_000 + i, "roadblock_ids": ["7", "8"],
        "can_bus": rng.normal(size=18), "ego2global": np.eye(4), "driving_command": np.array([0, 1, 0, 0]),
        "traffic_lights": [(12, True)], "speed": np.float64(3.25), "count": np.int64(5), "flag": np.bool_(True),
        "anns": {"gt_boxes": rng.normal(size=(3, 7)).astype(np.float32), "gt_names": np.array(["vehicle", "ped", "x"]),
                 "track_tokens": np.array(["a", "b", None], dtype=object), "empty": np.zeros((0, 7)),
                 "fortran": np.asfortranarray(rng.normal(size=(2, 3))), "strided": np.arange(10)[::3]},
    } for i in range(3)]


def _load_in_fresh_interpreter(tmp_path: Path, data: bytes, reference: object) -> str:
    script, path, ref = tmp_path / "loader.py", tmp_path / "log.pkl", tmp_path / "reference.pkl"
    script.write_text(LOADER)
    path.write_bytes(data)
    ref.write_bytes(pickle.dumps(reference))
    result = subprocess.run([sys.executable, str(script), "load", str(path), str(ref)], capture_output=True, text=True,
                            timeout=120, check=True)
    return result.stdout.strip()


def test_written_pickle_bytes_name_no_numpy_core(tmp_path: Path) -> None:
    path = write_log_pickle(tmp_path / "log.pkl", _frames())
    data = path.read_bytes()
    assert b"numpy._core" not in data
    assert b"numpy.core.multiarray" in data and b"_reconstruct" in data  # the names numpy 1.x pickles carry
    assert pickle.dumps(_frames(), protocol=pickle.HIGHEST_PROTOCOL).count(b"numpy._core") > 0  # stdlib would
    assert not list(tmp_path.glob(".log.pkl.*"))  # temp file renamed away


def test_written_pickle_loads_with_numpy_core_hidden(tmp_path: Path) -> None:
    frames = _frames()
    assert _load_in_fresh_interpreter(tmp_path, dumps_numpy_portable(frames), frames) == "EQUAL"


def test_stdlib_pickle_fails_with_numpy_core_hidden(tmp_path: Path) -> None:
    # The control: the hiding reproduces numpy 1.x's ModuleNotFoundError on a plain numpy 2 pickle.
    frames = _frames()
    out = _load_in_fresh_interpreter(tmp_path, pickle.dumps(frames, protocol=pickle.HIGHEST_PROTOCOL), frames)
    assert out.startswith("MODULE_NOT_FOUND numpy._core")


def test_log_writer_pickle_loads_with_numpy_core_hidden(tmp_path: Path) -> None:
    rig = default_camera_rig((64, 32))
    with LogWriter(tmp_path / "data", "test", "log_x", camera_rig=rig) as log:
        for i in range(3):
            log.add_frame(FrameRecord(
                token=deterministic_token(f"x{i}"), timestamp_us=1_000_000 + 500_000 * i,
                ego_pose=np.array([10.0 + i, 5.0, 0.1]), roadblock_ids=["7"],
                boxes_ego=np.array([[3.0, 1.0, 0.5, 4.0, 2.0, 1.5, 0.3]]), names=["vehicle"],
                velocities_ego=np.array([[1.0, 2.0, 0.0]]), track_tokens=["a"]))
    data = log.pickle_path.read_bytes()
    assert b"numpy._core" not in data
    frames = pickle.loads(data)
    assert _load_in_fresh_interpreter(tmp_path, data, frames) == "EQUAL"
    assert frames[0]["cams"]["CAM_F0"]["sensor2lidar_rotation"].shape == (3, 3)


def test_written_pickle_loads_under_numpy_2_without_deprecation_warnings() -> None:
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy 2 warns on numpy.core names other than _reconstruct / scalar
        loaded = pickle.loads(dumps_numpy_portable(_frames()))
    assert loaded[0]["anns"]["gt_names"].tolist() == ["vehicle", "ped", "x"]


@pytest.mark.parametrize("protocol", [2, 4, pickle.HIGHEST_PROTOCOL])
def test_reader_loads_old_and_new_pickles(tmp_path: Path, protocol: int) -> None:
    frames = _frames()
    old = tmp_path / "old.pkl"
    old.write_bytes(pickle.dumps(frames, protocol=protocol))  # as the writer wrote them before (numpy._core names)
    new = tmp_path / "new.pkl"
    new.write_bytes(dumps_numpy_portable(frames, protocol=protocol))
    for path in (old, new):
        loaded = load_log_pickle(path)
        assert len(loaded) == 3 and loaded[1]["token"] == frames[1]["token"]
        np.testing.assert_array_equal(loaded[2]["anns"]["gt_boxes"], frames[2]["anns"]["gt_boxes"])
        assert loaded[0]["anns"]["gt_names"].dtype == frames[0]["anns"]["gt_names"].dtype
        assert loaded[0]["anns"]["fortran"].flags.f_contiguous
        assert type(loaded[0]["speed"]) is np.float64 and loaded[0]["speed"] == 3.25
        assert loaded[0]["can_bus"].flags.writeable  # loaded arrays are ordinary, writeable arrays
