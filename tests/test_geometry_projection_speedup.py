"""The O(N) winner selection and the batched torch projection equal the reference algorithm
(RangeNet++: argsort by range, then scatter) pixel for pixel, ties and unusable points included."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pyfu_registry.geometry.spherical import spherical_projection
from pyfu_registry.geometry.spherical_torch import spherical_projection_batched

FIELDS = ("proj_x", "proj_y", "unproj_range", "index_image", "images", "mask")


def scan(n: int, seed: int, duplicates: int = 0) -> np.ndarray:
    """Random N x 4 points, with ``duplicates`` exact copies (range ties in one pixel) and one
    origin, NaN and inf point each."""
    rng = np.random.default_rng(seed)
    pts = np.concatenate([rng.normal(size=(n, 3)) * [20, 20, 2], rng.random((n, 1))], axis=1)
    odd = [[0, 0, 0, 0.5], [np.nan, 1, 1, 0.5], [5, np.inf, 1, 0.5], [3, 1, -np.inf, 0.5]]
    return np.concatenate([pts, pts[:duplicates], odd]).astype(np.float32)


def project(points: np.ndarray, h: int, w: int, selection: str = "minimum"):
    return spherical_projection(points[:, :3], points[:, 3], height=h, width=w, fov_up=3.0, fov_down=-25.0,
                                winner_selection=selection)


def assert_same(ours, reference) -> None:
    for field in FIELDS:
        a, b = np.asarray(getattr(ours, field)), np.asarray(getattr(reference, field))
        assert a.dtype == b.dtype, field
        np.testing.assert_array_equal(a, b, err_msg=field)


@pytest.mark.parametrize("duplicates", [0, 300])
@pytest.mark.parametrize("hw", [(16, 64), (64, 2048)])
def test_minimum_selection_equals_argsort_reference(duplicates, hw):
    points = scan(4000, seed=3, duplicates=duplicates)
    assert_same(project(points, *hw), project(points, *hw, "argsort"))


def test_ties_resolve_as_the_reference_argsort():
    # Two exact copies in one pixel: only the reference's argsort order says which one wins.
    points = np.array([[10, 0, 0, 0.1], [10, 0, 0, 0.2], [20, 0, 0, 0.3]] * 40, dtype=np.float32)
    ours, reference = project(points, 64, 2048), project(points, 64, 2048, "argsort")
    assert_same(ours, reference)
    assert ours.mask.sum() == 1 and points[ours.index_image[ours.mask][0], 0] == 10


def test_unusable_points_claim_no_pixel():
    points = scan(0, seed=0)  # origin, NaN, +inf, -inf only
    p = project(points, 64, 2048)
    assert not p.mask.any() and (p.images == -1).all()


def test_origin_parks_at_row_0_column_half_width():
    p = spherical_projection(np.zeros((1, 3), np.float32), height=64, width=2048, fov_up=3.0, fov_down=-25.0)
    assert (int(p.proj_y[0]), int(p.proj_x[0])) == (0, 1024)


def test_empty_scan_projects_to_empty_images():
    p = project(np.zeros((0, 4), np.float32), 16, 64)
    assert p.num_points == 0 and not p.mask.any() and p.images.shape == (5, 16, 64)


def test_views_are_the_channels():
    points = scan(500, seed=1)
    p = project(points, 16, 64)
    np.testing.assert_array_equal(p.xyz_image[p.mask], points[p.index_image[p.mask], :3])
    np.testing.assert_array_equal(p.remission_image[p.mask], points[p.index_image[p.mask], 3])


@pytest.mark.parametrize("hw", [(16, 64), (64, 512)])
def test_batched_torch_projection_equals_numpy_on_cpu(hw):
    scans = [scan(3000, seed=5, duplicates=200), scan(1000, seed=6), np.zeros((0, 4), np.float32)]
    longest = max(len(s) for s in scans)
    padded = np.zeros((len(scans), longest, 4), np.float32)
    for i, s in enumerate(scans):
        padded[i, :len(s)] = s
    batch = spherical_projection_batched(torch.from_numpy(padded), torch.tensor([len(s) for s in scans]),
                                         height=hw[0], width=hw[1], fov_up=3.0, fov_down=-25.0)
    for i, s in enumerate(scans):
        reference, n = project(s, *hw, "argsort"), len(s)
        np.testing.assert_array_equal(batch.proj_x[i, :n].numpy(), reference.proj_x)
        np.testing.assert_array_equal(batch.proj_y[i, :n].numpy(), reference.proj_y)
        np.testing.assert_array_equal(batch.unproj_range[i, :n].numpy(), reference.unproj_range)
        np.testing.assert_array_equal(batch.index_image[i].numpy(), reference.index_image)
        np.testing.assert_array_equal(batch.images[i].numpy(), reference.images)
        np.testing.assert_array_equal(batch.mask[i].numpy(), reference.mask)
        assert (batch.proj_x[i, n:] == 0).all() and (batch.unproj_range[i, n:] == 0).all()
