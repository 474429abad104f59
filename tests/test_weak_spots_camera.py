"""Camera-geometry edge cases the mutation run found untested: a 3x4 ``Tr``, bad shapes named in
the error, the overlap crop's margin and image clamps, and the union over scans."""

from __future__ import annotations

import numpy as np
import pytest

from pyfu_registry.errors import PyfuError
from pyfu_registry.geometry.camera import (
    normalise_pixels,
    overlap_crop,
    overlap_crop_from_scans,
    project_to_image,
    projection_mapping,
)
from pyfu_registry.geometry.spherical import spherical_projection
from pyfu_registry.specs import Crop

# A fourth column as in KITTI's P2 (the stereo baseline): it makes Tr's bottom row count.
P2 = np.array([[100.0, 0.0, 50.0, 4.5], [0.0, 100.0, 20.0, 0.2], [0.0, 0.0, 1.0, 0.003]])
TR = np.array([[0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0], [1.0, 0.0, 0.0, 0.0]])  # lidar x forward -> camera z


def _scan(seed: int = 0, n: int = 400) -> np.ndarray:
    rng = np.random.default_rng(seed)
    points = rng.uniform(-30, 30, (n, 3))
    points[:, 2] = rng.uniform(-2, 0.3, n)
    return points


def test_tr_given_as_3x4_equals_the_4x4_form():
    points = _scan()
    uv34, in34 = project_to_image(points, P2, TR, (40, 100))
    uv44, in44 = project_to_image(points, P2, np.vstack([TR, [0, 0, 0, 1]]), (40, 100))
    assert in34.any() and (~in34).any()
    np.testing.assert_array_equal(in34, in44)
    np.testing.assert_array_equal(uv34, uv44)


def test_points_of_the_wrong_shape_are_named():
    with pytest.raises(ValueError, match=r"points must be N x 3, got shape \(4,\)"):
        project_to_image(np.zeros(4), P2, TR, (40, 100))


def _projection(points, height=16, width=128):
    return spherical_projection(points.astype(np.float32), height=height, width=width, fov_up=3.0, fov_down=-25.0)


def test_overlap_crop_margin_and_clamps():
    points = _scan(1, 2000)
    proj = _projection(points)
    _, in_view = project_to_image(points, P2, TR, (40, 100))
    rows, cols = proj.proj_y[in_view], proj.proj_x[in_view]
    tight = overlap_crop(proj, in_view)
    assert (tight.top, tight.left) == (rows.min(), cols.min())
    assert (tight.top + tight.height - 1, tight.left + tight.width - 1) == (rows.max(), cols.max())
    grown = overlap_crop(proj, in_view, margin=3)
    assert grown.left == max(cols.min() - 3, 0) and grown.left + grown.width - 1 == min(cols.max() + 3, 127)
    assert grown.top == max(rows.min() - 3, 0) and grown.top + grown.height - 1 == min(rows.max() + 3, 15)
    whole = overlap_crop(proj, in_view, margin=500)  # clamped to the image on every side
    assert (whole.top, whole.left, whole.height, whole.width) == (0, 0, 16, 128)
    one = np.zeros(proj.num_points, dtype=bool)
    one[np.argmax(in_view)] = True
    single = overlap_crop(proj, one, margin=1)  # a one-pixel box grown by one, clamped at 0 only
    y, x = proj.proj_y[one][0], proj.proj_x[one][0]
    assert (single.top, single.left) == (max(y - 1, 0), max(x - 1, 0))
    assert single.top + single.height - 1 == min(y + 1, 15) and single.left + single.width - 1 == min(x + 1, 127)


def test_overlap_crop_errors_say_what_is_wrong():
    points = _scan(2)
    proj = _projection(points)
    with pytest.raises(ValueError, match=f"in_view has 3 entries for {len(points)} points"):
        overlap_crop(proj, np.ones(3, dtype=bool))
    with pytest.raises(PyfuError, match="no point of the scan projects into the camera image"):
        overlap_crop(proj, np.zeros(len(points), dtype=bool))
    with pytest.raises(PyfuError, match="no point of any scan projects into the camera image"):
        overlap_crop_from_scans([(proj, np.zeros(len(points), dtype=bool))])


def test_overlap_crop_from_scans_is_the_union_with_margin():
    scans = []
    for seed in (3, 4, 5):
        points = _scan(seed, 800)
        _, in_view = project_to_image(points, P2, TR, (40, 100))
        scans.append((_projection(points), in_view))
    scans.append((_projection(_scan(6)), np.zeros(400, dtype=bool)))  # a scan without overlap is skipped
    crops = [overlap_crop(p, v) for p, v in scans[:3]]
    union = overlap_crop_from_scans(scans, margin=2)
    top = max(min(c.top for c in crops) - 2, 0)
    left = max(min(c.left for c in crops) - 2, 0)
    bottom = min(max(c.top + c.height - 1 for c in crops) + 2, 15)
    right = min(max(c.left + c.width - 1 for c in crops) + 2, 127)
    assert (union.top, union.left, union.height, union.width) == (top, left, bottom - top + 1, right - left + 1)


def test_normalise_pixels_keeps_the_last_axis_for_uv():
    uv = np.array([[[0.0, 0.0], [100.0, 40.0]], [[50.0, 20.0], [25.0, 10.0]]])  # 2 x 2 x (u, v)
    out = normalise_pixels(uv, (40, 100))
    assert out.shape == (2, 2, 2)
    np.testing.assert_allclose(out[0, 1], [1.0, 1.0])
    np.testing.assert_allclose(out[1, 0], [0.0, 0.0])
    np.testing.assert_allclose(out[1, 1], [-0.5, -0.5])


def test_projection_mapping_checks_sizes_and_crop():
    points = _scan(7)
    proj = _projection(points)
    uv, in_view = project_to_image(points, P2, TR, (40, 100))
    crop = Crop(top=0, left=0, height=16, width=128)
    with pytest.raises(ValueError, match="one entry per point"):
        projection_mapping(proj, uv[:-1], in_view, crop, (40, 100))
    with pytest.raises(ValueError, match="one entry per point"):
        projection_mapping(proj, uv, in_view[:-1], crop, (40, 100))
    with pytest.raises(ValueError, match="does not fit a 16x128 range view"):
        projection_mapping(proj, uv, in_view, Crop(top=4, left=0, height=16, width=128), (40, 100))
    mapping = projection_mapping(proj, uv, in_view, crop, (40, 100))
    winners = proj.index_image
    valid = (winners >= 0) & in_view[np.maximum(winners, 0)]
    np.testing.assert_array_equal(mapping[2] == 1.0, valid)


# --- what the second mutation run found ---------------------------------------------------------

def test_float32_calibration_is_computed_in_float64():
    """Matrices given in float32 (as read from some files) give the float64 result, bit for bit."""
    from pyfu_registry.geometry.camera import project_pinhole

    points = _scan(3, 2000)
    a = 0.3  # a yaw, so that the products of the matrices round differently in float32
    yaw = np.array([[np.cos(a), -np.sin(a), 0.0, 0.7], [np.sin(a), np.cos(a), 0.0, -0.3], [0.0, 0.0, 1.0, 0.1]])
    tr = TR @ np.vstack([yaw, [0, 0, 0, 1]])
    K, extrinsic = P2[:, :3], np.vstack([tr, [0, 0, 0, 1]])
    hw = (40, 100)
    p32, t32 = P2.astype(np.float32), extrinsic.astype(np.float32)
    assert not np.array_equal(p32 @ t32, p32.astype(np.float64) @ t32.astype(np.float64))  # float32 rounds here
    single = project_to_image(points, p32, tr.astype(np.float32), hw)
    for low, high in ((single,
                       project_to_image(points, P2.astype(np.float32).astype(np.float64),
                                        tr.astype(np.float32).astype(np.float64), hw)),
                      (project_pinhole(points, K.astype(np.float32), extrinsic.astype(np.float32), hw),
                       project_pinhole(points, K.astype(np.float32).astype(np.float64),
                                       extrinsic.astype(np.float32).astype(np.float64), hw))):
        np.testing.assert_array_equal(low[1], high[1])
        np.testing.assert_array_equal(low[0], high[0])
    uv = normalise_pixels(np.array([[1.0, 3.0]], dtype=np.float32), hw)
    assert uv.dtype == np.float64 and uv.tolist() == [[2.0 / 100 - 1.0, 6.0 / 40 - 1.0]]


def test_view_bounds_exactly_at_the_edges_and_near_depth():
    """v = 0 is in, v = H is out (half-open, like u); any positive depth counts, also below 1 m."""
    P = np.array([[10.0, 0.0, 0.0, 0.0], [0.0, 10.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
    identity = np.eye(4)
    h, w = 20, 30
    # camera-frame points (x, y, z): pixel (u, v) = (10 x / z, 10 y / z)
    points = np.array([[1.0, 0.0, 1.0],     # v = 0: in
                       [1.0, 2.0, 1.0],     # v = 20 = H: out
                       [0.1, 0.1, 0.5],     # depth 0.5: in
                       [1.0, 1.999, 1.0],   # v just below H: in
                       [1.0, 1.0, 0.0],     # depth 0: out (division by zero, no warning)
                       [0.0, 0.0, 0.0]])    # 0 / 0: out (no warning)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        uv, in_view = project_to_image(points, P, identity, (h, w))
    assert in_view.tolist() == [True, False, True, True, False, False]
    assert np.isnan(uv[~in_view]).all() and uv[2].tolist() == [2.0, 2.0]


def test_overlap_crop_takes_any_mask_shape_and_integer_masks():
    points = _scan(4)
    proj = _projection(points)
    uv, in_view = project_to_image(points, P2, TR, (40, 100))
    expected = overlap_crop(proj, in_view)
    assert overlap_crop(proj, in_view.reshape(-1, 1)) == expected
    assert overlap_crop(proj, in_view.astype(np.int64)) == expected  # 0/1 integers are a mask, not indices
    mapping = projection_mapping(proj, uv, in_view.astype(np.int64).reshape(-1, 1), expected, (40, 100))
    np.testing.assert_array_equal(mapping, projection_mapping(proj, uv, in_view, expected, (40, 100)))


def test_messages_are_exact():
    points = _scan(2)
    proj = _projection(points)
    none = np.zeros(len(points), dtype=bool)
    with pytest.raises(PyfuError, match="^no point of the scan projects into the camera image: no overlap crop$"):
        overlap_crop(proj, none)
    with pytest.raises(PyfuError, match="^no point of any scan projects into the camera image: no overlap crop$"):
        overlap_crop_from_scans([(proj, none)])
    uv, in_view = project_to_image(points, P2, TR, (40, 100))
    with pytest.raises(ValueError, match="^pixels_uv and in_view need one entry per point of the projection$"):
        projection_mapping(proj, uv[:-1], in_view, Crop(0, 0, 4, 4), (40, 100))


def test_an_empty_scan_has_an_empty_mapping():
    proj = _projection(np.zeros((0, 3)))
    mapping = projection_mapping(proj, np.zeros((0, 2)), np.zeros(0, dtype=bool), Crop(0, 0, 4, 6), (40, 100))
    assert mapping.shape == (3, 4, 6) and mapping.dtype == np.float32 and not mapping.any()
