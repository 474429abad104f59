"""Geometry / post-processing / evaluation timings on a synthetic HDL-64E-like scan (CPU).

Run: ``.venv/bin/python benchmarks/bench_geometry.py [--points 120000] [--repeats 7] [--threads N]``.
Prints the median wall time of each stage over the repeats; the spherical projection (ours, and
the batched torch version on CPU) beside the reference algorithm (RangeNet++'s laserscan.py:
argsort by range, then scatter), measured in the same run, after checking all three agree.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from pyfu_registry.geometry import (
    SphericalProjection,
    overlap_crop,
    pool_mapping,
    project_to_image,
    projection_mapping,
    spherical_projection,
)
from pyfu_registry.geometry.spherical_torch import spherical_projection_batched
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


def reference_projection(points: np.ndarray, remission: np.ndarray, height: int, width: int,
                         fov_up: float, fov_down: float) -> dict[str, np.ndarray]:
    """The reference algorithm as RangeNet++ runs it: per-point pixels, argsort by range, one
    scatter per image in order of decreasing range (the last write, the closest point, wins)."""
    up, down = fov_up / 180.0 * np.pi, fov_down / 180.0 * np.pi
    fov = abs(down) + abs(up)
    depth = np.linalg.norm(points, 2, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        yaw, pitch = -np.arctan2(points[:, 1], points[:, 0]), np.arcsin(points[:, 2] / depth)
    px = np.clip(np.nan_to_num(np.floor(0.5 * (yaw / np.pi + 1.0) * width), nan=0.0), 0, width - 1).astype(np.int64)
    py = np.clip(np.nan_to_num(np.floor((1.0 - (pitch + abs(down)) / fov) * height), nan=0.0), 0, height - 1).astype(np.int64)
    order = np.argsort(depth)[::-1]
    order = order[np.isfinite(depth[order]) & (depth[order] > 0)]
    y, x = py[order], px[order]
    images = {"range": np.full((height, width), -1, np.float32), "xyz": np.full((height, width, 3), -1, np.float32),
              "remission": np.full((height, width), -1, np.float32), "index": np.full((height, width), -1, np.int64)}
    images["range"][y, x] = depth[order]
    images["xyz"][y, x] = points[order]
    images["remission"][y, x] = remission[order]
    images["index"][y, x] = order
    return images


def check_agreement(ours: SphericalProjection, reference: dict[str, np.ndarray], batched) -> None:
    """Stop the benchmark unless the three projections are identical."""
    pairs = [(ours.index_image, reference["index"]), (ours.range_image, reference["range"]),
             (ours.xyz_image, reference["xyz"]), (ours.remission_image, reference["remission"]),
             (batched.index_image[0].numpy(), reference["index"]), (batched.images[0].numpy(), ours.images)]
    if not all(np.array_equal(a, b) for a, b in pairs):
        raise SystemExit("projections disagree with the reference algorithm")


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

    view = {"height": 64, "width": 2048, "fov_up": 3.0, "fov_down": -25.0}
    batch = torch.from_numpy(scan)[None]
    check_agreement(proj, reference_projection(pts, rem, **view), spherical_projection_batched(batch, **view))
    t_ours = median_time(lambda: spherical_projection(pts, rem, **view), args.repeats)
    t_reference = median_time(lambda: reference_projection(pts, rem, **view), args.repeats)
    t_torch = median_time(lambda: spherical_projection_batched(batch, **view), args.repeats)
    batch4 = batch.expand(4, -1, -1).contiguous()
    t_torch4 = median_time(lambda: spherical_projection_batched(batch4, **view), args.repeats) / 4
    rows = [
        ("spherical projection 64x2048, reference algorithm (argsort + scatter)", t_reference),
        (f"spherical projection 64x2048, ours (numpy, O(N) winners) [{t_ours / t_reference:.2f}x reference]",
         t_ours),
        (f"spherical projection 64x2048, torch batched CPU, batch 1 [{t_torch / t_reference:.2f}x reference]",
         t_torch),
        (f"spherical projection 64x2048, torch batched CPU, batch 4, per scan [{t_torch4 / t_reference:.2f}x]",
         t_torch4),
    ]
    if torch.cuda.is_available():
        batch_gpu = batch4.cuda()

        def on_gpu():
            spherical_projection_batched(batch_gpu, **view)
            torch.cuda.synchronize()

        rows.append(("spherical projection 64x2048, torch batched CUDA, batch 4, per scan",
                     median_time(on_gpu, args.repeats) / 4))
    rows += [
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
