"""Synthetic street scenes in the SemanticKITTI layout: the embedded default data set.

``scene`` builds a street from primitives with materials, ``raycast`` intersects rays with it,
``lidar`` scans it with a multi-beam lidar, ``camera`` renders it with a KITTI-like pinhole
camera and ``writer`` writes a data set (``pyfu data synth``). See :mod:`.scene` for how the
scenes make camera+lidar fusion matter.
"""

from .camera import kitti_like_calibration, render
from .lidar import ScannerConfig, beam_directions, scan
from .scene import MATERIALS, Material, Scene, generate_street
from .writer import STATS_FILE, SynthConfig, read_stats, write_dataset

__all__ = [
    "MATERIALS", "Material", "STATS_FILE", "Scene", "ScannerConfig", "SynthConfig", "beam_directions",
    "generate_street", "kitti_like_calibration", "read_stats", "render", "scan", "write_dataset",
]
