"""Range-view options for PandaSet: the yaw-0 axis (``forward``), one row per laser of a beam
table (``row_elevations_deg``), the Pandar64 table itself, and the flip across the right axis."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pyfu_registry.data.beam_tables import load_beam_table
from pyfu_registry.data.config import RangeImageConfig
from pyfu_registry.data.transforms import flip_projection
from pyfu_registry.geometry.spherical import _reference_pixels, spherical_pixels, spherical_projection
from pyfu_registry.geometry.spherical_torch import spherical_projection_batched

VIEW = {"height": 64, "width": 360, "fov_up": 15.0, "fov_down": -25.0}


def _points(n: int = 4000, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-40, 40, (n, 2)), rng.uniform(-4, 3, n), rng.uniform(0, 1, n)].astype(np.float32)


def test_pandar64_table() -> None:
    table = load_beam_table("pandar64")
    assert len(table) == 64
    assert table.elevation_deg[0] == 14.87 and table.elevation_deg[-1] == -24.909
    assert table.azimuth_offset_deg[8] == 5.208  # channel 9
    rows = table.row_elevations_deg()
    assert len(rows) == 64 and all(a > b for a, b in zip(rows, rows[1:]))
    assert table.row_elevations_deg(32) == rows[::2]
    with pytest.raises(ValueError, match="48 beams must divide it"):
        table.row_elevations_deg(48)
    with pytest.raises(ValueError, match="unknown beam table 'hdl64'"):
        load_beam_table("hdl64")


def test_each_laser_fills_its_own_row_where_the_uniform_pitch_merges_them() -> None:
    elevations = np.asarray(load_beam_table("pandar64").row_elevations_deg())
    yaw = np.linspace(-np.pi, np.pi, 64, endpoint=False)
    el = np.deg2rad(elevations)
    points = np.c_[np.cos(el) * np.cos(yaw), np.cos(el) * np.sin(yaw), np.sin(el)] * 10.0
    _, per_laser, _ = spherical_pixels(points, **VIEW, row_elevations_deg=elevations)
    assert per_laser.tolist() == list(range(64))
    _, uniform, _ = spherical_pixels(points, **VIEW)
    assert len(np.unique(uniform)) == 29
    # Nearest laser: a hair above the border between rows 20 and 21 is row 20, a hair below is 21.
    border = np.deg2rad((elevations[20] + elevations[21]) / 2)
    near = np.array([[np.cos(border + 1e-5), 0.0, np.sin(border + 1e-5)], [np.cos(border - 1e-5), 0, np.sin(border - 1e-5)]])
    assert spherical_pixels(near, **VIEW, row_elevations_deg=elevations)[1].tolist() == [20, 21]
    # Above the top laser and below the bottom one: the outermost rows.
    far = np.array([[1.0, 0, 1.0], [1.0, 0, -1.0]])
    assert spherical_pixels(far, **VIEW, row_elevations_deg=elevations)[1].tolist() == [0, 63]


def test_defaults_stay_rangenet() -> None:
    points = _points()
    ours = spherical_pixels(points[:, :3], **VIEW)
    reference = _reference_pixels(points[:, :3], 64, 360, 15.0, -25.0)
    for a, b in zip(ours, reference):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("forward, turn", [("-y", lambda p: np.c_[-p[:, 1], p[:, 0]]),
                                           ("+y", lambda p: np.c_[p[:, 1], -p[:, 0]]),
                                           ("-x", lambda p: np.c_[-p[:, 0], -p[:, 1]])])
def test_forward_axis_is_the_x_forward_view_of_the_turned_scan(forward, turn) -> None:
    points = _points()
    turned = points.copy()
    turned[:, :2] = turn(points)
    ours = spherical_projection(points[:, :3], points[:, 3], **VIEW, forward=forward)
    expected = spherical_projection(turned[:, :3], turned[:, 3], **VIEW)
    np.testing.assert_array_equal(ours.proj_x, expected.proj_x)
    np.testing.assert_array_equal(ours.index_image, expected.index_image)
    with pytest.raises(ValueError, match="forward must be one of"):
        spherical_pixels(points, **VIEW, forward="x")


@pytest.mark.parametrize("forward, lateral", [("+x", 1), ("-y", 0)])
def test_flip_is_the_projection_of_the_mirrored_scan(forward, lateral) -> None:
    points = _points(seed=3)
    mirrored = points.copy()
    mirrored[:, lateral] *= -1
    rows = load_beam_table("pandar64").row_elevations_deg()
    flipped = flip_projection(spherical_projection(points[:, :3], points[:, 3], **VIEW, forward=forward,
                                                   row_elevations_deg=rows), forward)
    expected = spherical_projection(mirrored[:, :3], mirrored[:, 3], **VIEW, forward=forward, row_elevations_deg=rows)
    np.testing.assert_array_equal(flipped.index_image, expected.index_image)
    np.testing.assert_array_equal(flipped.images, expected.images)


def test_batched_projection_takes_the_same_options() -> None:
    points = _points(seed=5)
    rows = load_beam_table("pandar64").row_elevations_deg(32)
    view = {**VIEW, "height": 32}
    single = spherical_projection(points[:, :3], points[:, 3], **view, forward="-y", row_elevations_deg=rows)
    batched = spherical_projection_batched(torch.from_numpy(points)[None], **view, forward="-y", row_elevations_deg=rows)
    np.testing.assert_array_equal(batched.index_image[0].numpy(), single.index_image)
    np.testing.assert_array_equal(batched.images[0].numpy(), single.images)


def test_recipe_beam_table_needs_a_height_it_can_fill() -> None:
    assert RangeImageConfig(height=32, width=720, beam_table="pandar64").row_elevations_deg()[0] == 14.87
    assert RangeImageConfig().row_elevations_deg() is None
    with pytest.raises(ValueError, match="48 beams must divide it"):
        RangeImageConfig(height=48, beam_table="pandar64")
