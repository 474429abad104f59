"""A spinning multi-beam lidar (HDL-64E-like by default) scanning a synthetic scene."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .raycast import cast
from .scene import MATERIAL_LABELS, MATERIAL_REMISSION, Scene


@dataclass(frozen=True)
class ScannerConfig:
    """Beams spread evenly from ``elevation_up_deg`` to ``elevation_down_deg``, or, with
    ``beam_table`` (a shipped table, :mod:`..beam_tables`), at the table's laser elevations and
    horizontal offsets (``beams`` thins the table); one firing per column, columns centred on the
    range-view columns of a ``columns``-wide image (plus each laser's offset)."""

    beams: int = 64
    columns: int = 2048
    elevation_up_deg: float = 2.0
    elevation_down_deg: float = -24.8
    mount_height_m: float = 1.73
    max_range_m: float = 120.0
    range_noise_m: float = 0.02
    remission_noise: float = 0.03
    dropout: float = 0.03
    beam_table: str | None = None


def beam_angles_deg(config: ScannerConfig) -> tuple[np.ndarray, np.ndarray]:
    """Elevation and horizontal offset (degrees) of each beam, top beam first."""
    if config.beam_table is None:
        return np.linspace(config.elevation_up_deg, config.elevation_down_deg, config.beams), np.zeros(config.beams)
    from ..beam_tables import load_beam_table

    table = load_beam_table(config.beam_table).thinned(config.beams)
    order = np.argsort(-table.elevation_deg, kind="stable")
    return table.elevation_deg[order], table.azimuth_offset_deg[order]


def beam_directions(config: ScannerConfig) -> np.ndarray:
    """Unit ray directions (``beams * columns`` × 3, sensor frame x forward, y left, z up),
    beam-major, top beam first."""
    elevation_deg, offset_deg = beam_angles_deg(config)
    # Column j's centre in the range view: yaw = ((j + 0.5) / W * 2 - 1) * pi, and yaw = -atan2(y, x);
    # a laser's horizontal offset turns it further clockwise (yaw grows to the right).
    yaw = ((np.arange(config.columns) + 0.5) / config.columns * 2.0 - 1.0) * np.pi
    yaw = yaw[None, :] + np.deg2rad(offset_deg)[:, None]
    el = np.broadcast_to(np.deg2rad(elevation_deg)[:, None], yaw.shape)
    az = -yaw
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=-1).reshape(-1, 3)


def scan(scene: Scene, sensor_xy: tuple[float, float], config: ScannerConfig,
         rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """One sweep from a sensor at world ``(x, y, mount_height)`` whose axes are the world's.

    Returns points (N × 4 float32: x, y, z in the sensor frame, remission in [0, 1]) and their raw
    SemanticKITTI label ids (N uint32). Misses (sky, beyond range) and random dropouts give no point.
    """
    dirs = beam_directions(config)
    origin = np.array([sensor_xy[0], sensor_xy[1], config.mount_height_m])
    hits = cast(scene, origin, dirs, max_range=config.max_range_m)
    noise = rng.normal(0.0, config.range_noise_m, size=len(dirs))
    rem_noise = rng.normal(0.0, config.remission_noise, size=len(dirs))
    keep = hits.hit & (rng.random(len(dirs)) >= config.dropout)
    material = hits.material[keep]
    ranges = hits.t[keep] + noise[keep]
    points = np.empty((int(keep.sum()), 4), dtype=np.float32)
    points[:, :3] = dirs[keep] * ranges[:, None]
    points[:, 3] = np.clip(MATERIAL_REMISSION[material] + rem_noise[keep], 0.0, 1.0)
    return points, MATERIAL_LABELS[material]
