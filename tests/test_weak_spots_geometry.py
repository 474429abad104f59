"""Spherical-projection edge cases the mutation run found untested: input shapes and dtypes,
the origin point, the image border at yaw = pi, short ranges, and remission shapes."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from pyfu_registry.geometry.spherical import spherical_pixels, spherical_projection

H, W, UP, DOWN = 16, 64, 3.0, -25.0


def project(points, remission=None):
    return spherical_projection(np.asarray(points), remission, height=H, width=W, fov_up=UP, fov_down=DOWN)


def pixels_in(points: np.ndarray, dtype, height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The projection's pixel formula evaluated in ``dtype`` (as RangeNet++'s laserscan.py does)."""
    points = points.astype(dtype)
    depth = np.linalg.norm(points, 2, axis=1)
    yaw, pitch = -np.arctan2(points[:, 1], points[:, 0]), np.arcsin(points[:, 2] / depth)
    fov_down, fov = DOWN / 180.0 * np.pi, (abs(DOWN) + abs(UP)) / 180.0 * np.pi
    col = np.clip(np.floor(0.5 * (yaw / np.pi + 1.0) * width), 0, width - 1).astype(np.int64)
    row = np.clip(np.floor((1.0 - (pitch + abs(fov_down)) / fov) * height), 0, height - 1).astype(np.int64)
    return col, row


@pytest.mark.parametrize("shape", [(5,), (5, 2), (2, 3, 3)])
def test_points_of_the_wrong_shape_are_refused_naming_it(shape):
    with pytest.raises(ValueError, match=r"points must be N x 3 .*got shape " + str(shape).replace("(", r"\(")
                       .replace(")", r"\)")):
        project(np.zeros(shape, dtype=np.float32))


def test_extra_columns_are_not_part_of_the_geometry():
    rng = np.random.default_rng(1)
    xyzr = rng.uniform(-20, 20, (200, 4)).astype(np.float32)
    with_extra, plain = project(xyzr), project(xyzr[:, :3])
    np.testing.assert_array_equal(with_extra.unproj_range, plain.unproj_range)
    np.testing.assert_array_equal(with_extra.index_image, plain.index_image)


def test_dtype_of_the_arithmetic_follows_the_points():
    # Near pixel borders float32 and float64 disagree: float64 scans compute in float64, float32
    # scans in float32, anything else (integers) is brought to float32 first.
    # Points on the column borders of a 64 x 2048 range view, at random ranges:
    height, width = 64, 2048
    border = (2 * np.arange(1, width) / width - 1) * np.pi
    ranges = np.random.default_rng(2).uniform(5, 50, len(border))
    points = np.stack([ranges * np.cos(-border), ranges * np.sin(-border), np.full(len(border), -0.5)], axis=1)
    col32, row32 = pixels_in(points, np.float32, height, width)
    col64, row64 = pixels_in(points, np.float64, height, width)
    assert (col32 != col64).any(), "the sample must reach the border cases"
    for given, (col, row) in [(points, (col64, row64)), (points.astype(np.float32), (col32, row32))]:
        proj_x, proj_y, _ = spherical_pixels(given, height=height, width=width, fov_up=UP, fov_down=DOWN)
        np.testing.assert_array_equal(proj_x, col)
        np.testing.assert_array_equal(proj_y, row)
    integers = np.round(points * 1000).astype(np.int32)  # millimetres
    proj_x, proj_y, _ = spherical_pixels(integers, height=height, width=width, fov_up=UP, fov_down=DOWN)
    col, row = pixels_in(integers.astype(np.float32), np.float32, height, width)
    np.testing.assert_array_equal(proj_x, col)
    np.testing.assert_array_equal(proj_y, row)


def test_origin_point_gets_row_0_silently_and_claims_nothing():
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "invalid value" / "divide by zero" warnings
        proj = project(np.array([[0.0, 0.0, 0.0], [10.0, 0.0, -1.0]], dtype=np.float32))
    # atan2(0, 0) = 0 puts it in the centre column; its NaN pitch becomes row 0.
    assert (proj.proj_x[0], proj.proj_y[0]) == (W // 2, 0)
    assert 0 not in proj.index_image


def test_yaw_of_exactly_pi_lands_in_the_last_column():
    # y = -0.0 behind the sensor: atan2(-0.0, -x) = -pi, yaw = +pi, column = W before clamping.
    proj = project(np.array([[-5.0, -0.0, -0.5], [5.0, 0.0, -0.5]], dtype=np.float32))
    assert proj.proj_x[0] == W - 1
    assert proj.index_image[proj.proj_y[0], W - 1] == 0


def test_points_closer_than_a_metre_still_claim_their_pixel():
    proj = project(np.array([[0.5, 0.0, -0.05], [0.0, 0.3, -0.01]], dtype=np.float32))
    assert proj.mask.sum() == 2
    assert proj.range_image[proj.proj_y[0], proj.proj_x[0]] == pytest.approx(np.hypot(0.5, 0.05))


def test_remission_as_a_column_and_of_the_wrong_length():
    points = np.array([[10.0, 0.0, -1.0], [0.0, 10.0, -1.0]], dtype=np.float32)
    proj = project(points, np.array([[0.25], [0.75]], dtype=np.float32))
    assert sorted(proj.remission_image[proj.mask].tolist()) == [0.25, 0.75]
    with pytest.raises(ValueError, match="remission has 3 values for 2 points"):
        project(points, np.zeros(3, dtype=np.float32))
