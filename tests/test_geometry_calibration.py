"""KITTI calib.txt / poses.txt parsing, writing and error messages."""

from __future__ import annotations

import numpy as np
import pytest

from pyfu_registry.errors import DataError
from pyfu_registry.geometry import load_kitti_calib, load_poses, write_kitti_calib, write_poses

P2 = np.array([[700.0, 0.0, 600.0, 45.0], [0.0, 700.0, 180.0, -0.3], [0.0, 0.0, 1.0, 0.005]])
TR = np.array([[0.0, -1.0, 0.0, 0.1], [0.0, 0.0, -1.0, -0.08], [1.0, 0.0, 0.0, -0.27]])


def calib_text(tr_key="Tr", drop=None, p2=None):
    rows = {f"P{i}": P2 for i in range(4)}
    rows[tr_key] = TR
    lines = [f"{k}: " + " ".join(repr(float(v)) for v in m.reshape(-1)) for k, m in rows.items() if k != drop]
    if p2 is not None:
        lines[2] = "P2: " + p2
    return "\n".join(lines) + "\n"


def test_parse_and_homogeneous_tr(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(calib_text())
    calib = load_kitti_calib(path)
    np.testing.assert_array_equal(calib.P2, P2)
    assert calib.Tr.shape == (4, 4)
    np.testing.assert_array_equal(calib.Tr[:3], TR)
    np.testing.assert_array_equal(calib.Tr[3], [0, 0, 0, 1])
    np.testing.assert_allclose(calib.velo_to_image, P2 @ calib.Tr)


def test_alias_and_extra_keys(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(calib_text(tr_key="Tr_velo_to_cam") + "calib_time: 09-Jan-2012 13:57:47\n")
    np.testing.assert_array_equal(load_kitti_calib(path).Tr[:3], TR)


@pytest.mark.parametrize(
    "text_kwargs, needle",
    [
        ({"drop": "Tr"}, "missing calibration key(s) Tr"),
        ({"p2": "1 2 3"}, "line 3: P2 has 3 values"),
        ({"p2": "1 2 3 4 5 6 7 8 9 10 11 x"}, "line 3: P2: unreadable number"),
    ],
)
def test_errors_name_file_and_line(tmp_path, text_kwargs, needle):
    path = tmp_path / "calib.txt"
    path.write_text(calib_text(**text_kwargs))
    with pytest.raises(DataError) as info:
        load_kitti_calib(path)
    assert str(path) in str(info.value)
    assert needle in str(info.value)


def test_missing_file(tmp_path):
    with pytest.raises(DataError, match="not found"):
        load_kitti_calib(tmp_path / "nope.txt")


def test_writer_round_trip(tmp_path):
    path = tmp_path / "calib.txt"
    write_kitti_calib(path, P2=P2, Tr=np.vstack([TR, [0, 0, 0, 1]]))
    calib = load_kitti_calib(path)
    np.testing.assert_allclose(calib.P2, P2, rtol=1e-12)
    np.testing.assert_allclose(calib.P0, P2, rtol=1e-12)
    np.testing.assert_allclose(calib.Tr[:3], TR, rtol=1e-12)
    write_kitti_calib(tmp_path / "again.txt", calib)
    np.testing.assert_allclose(load_kitti_calib(tmp_path / "again.txt").Tr, calib.Tr)


def test_poses(tmp_path):
    poses = np.tile(np.eye(4), (3, 1, 1))
    poses[:, 0, 3] = [0.0, 1.5, 3.0]
    path = tmp_path / "poses.txt"
    write_poses(path, poses)
    loaded = load_poses(path)
    assert loaded.shape == (3, 4, 4)
    np.testing.assert_allclose(loaded, poses)
    path.write_text(path.read_text() + "1 2 3\n")
    with pytest.raises(DataError, match=r"poses.txt: line 4: pose has 3 values"):
        load_poses(path)
