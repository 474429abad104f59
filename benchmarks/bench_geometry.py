"""Geometry / post-processing / evaluation timings on a synthetic HDL-64E-like scan (CPU).

Run: ``.venv/bin/python benchmarks/bench_geometry.py [--points 120000] [--repeats 7] [--threads N]``.
Prints the median wall time of each stage over the repeats.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from pyfu_registry.geometry import (
    overlap_crop,
    pool_mapping,
    project_to_image,
    projection_mapping,
    spherical_projection,
)
from pyfu_registry.metrics import ConfusionMatrix
from pyfu_registry.postprocess import knn_refine
from timing import median_time  # benchmarks/timing.py, beside this script

# KITTI odometry sequence 00-like calibration and image size.
P2 = np.array([[718.856, 0.0, 607.1928, 45.38225], [0.0, 718.856, 185.2157, -0.1130887], [0.0, 0.0, 1.0, 0.003779761]])
TR = np.array([[4.276802e-04, -9.999672e-01, -8.084491e-03, -1.198459e-02],
               [-7.210626e-03, 8.081198e-03, -9.999413e-01, -5.403984e-02],
               [9.999738e-01, 4.859485e-04, -7.206933e-03, -2.921968e-01],
               [0.0, 0.0, 0.0, 1.0]])
IMAGE_HW = (376, 1241)


def synthetic_scan(num_points: int, seed: int = 0) -> np.ndarray:
    """64 rings from +2 deg to -24.8 deg; ranges from a ground plane at -1.73 m and walls 8-40 m away."""
    rng = np.random.default_rng(seed)
    per_ring = num_points // 64
    elevation = np.deg2rad(np.repeat(np.linspace(2.0, -24.8, 64), per_ring))
    azimuth = np.tile(np.linspace(-np.pi, np.pi, per_ring, endpoint=False), 64)
    azimuth = azimuth + rng.normal(0, 1e-4, azimuth.shape)
    wall = 8 + 32 * (0.5 + 0.5 * np.sin(3 * azimuth) * np.cos(7 * azimuth))
    with np.errstate(divide="ignore"):
        ground = np.where(elevation < 0, 1.73 / np.sin(-elevation), np.inf)
    r = np.minimum(wall / np.maximum(np.cos(elevation), 1e-3), ground) + rng.normal(0, 0.02, azimuth.shape)
    r = np.clip(r, 1.0, 120.0)
    pts = np.stack([r * np.cos(elevation) * np.cos(azimuth), r * np.cos(elevation) * np.sin(azimuth),
                    r * np.sin(elevation), rng.random(azimuth.shape)], axis=1)
    return pts.astype(np.float32)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--points", type=int, default=120_000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--threads", type=int, default=0,
                        help="torch intra-op threads (0: torch's default). On a small shared machine 1 "
                        "avoids OpenMP threads waiting on busy cores, which inflates tiny ops 100x")
    args = parser.parse_args()
    if args.threads > 0:
        torch.set_num_threads(args.threads)

    scan = synthetic_scan(args.points)
    pts, rem = scan[:, :3], scan[:, 3]
    proj = spherical_projection(pts, rem, height=64, width=2048, fov_up=3.0, fov_down=-25.0)
    uv, in_view = project_to_image(pts, P2, TR, IMAGE_HW)
    crop = overlap_crop(proj, in_view)

    def mapping_all_scales():
        uv_, iv_ = project_to_image(pts, P2, TR, IMAGE_HW)
        m = torch.from_numpy(projection_mapping(proj, uv_, iv_, crop, IMAGE_HW))[None]
        return [pool_mapping(m, s) for s in ((2, 4), (4, 8), (8, 16))]

    rng = np.random.default_rng(1)
    proj_labels = torch.from_numpy(rng.integers(0, 20, (64, 2048)))
    t_range = torch.from_numpy(proj.range_image)
    t_unproj = torch.from_numpy(proj.unproj_range)
    t_px, t_py = torch.from_numpy(proj.proj_x), torch.from_numpy(proj.proj_y)
    gt = rng.integers(0, 20, pts.shape[0])
    pred = rng.integers(0, 20, pts.shape[0])

    def evaluation():
        cm = ConfusionMatrix(20)
        cm.update(pred, gt)
        return cm.iou(), cm.miou()

    rows = [
        ("spherical projection 64x2048", median_time(
            lambda: spherical_projection(pts, rem, height=64, width=2048, fov_up=3.0, fov_down=-25.0), args.repeats)),
        (f"camera projection + mapping {crop.height}x{crop.width} + pool (2,4),(4,8),(8,16)",
         median_time(mapping_all_scales, args.repeats)),
        ("kNN post-processing (k=5, 5x5, CPU)", median_time(
            lambda: knn_refine(t_range, t_unproj, proj_labels, t_px, t_py, num_classes=20), args.repeats)),
        ("evaluation (confusion accumulate + IoU)", median_time(evaluation, args.repeats)),
    ]
    print(f"synthetic scan: {pts.shape[0]} points, {int(proj.mask.sum())} filled pixels, "
          f"{int(in_view.sum())} in camera view, crop {crop}; torch threads {torch.get_num_threads()}; "
          f"median of {args.repeats}")
    width = max(len(name) for name, _ in rows)
    print(f"{'stage':<{width}}  median ms")
    for name, seconds in rows:
        print(f"{name:<{width}}  {1000 * seconds:9.2f}")


if __name__ == "__main__":
    main()
