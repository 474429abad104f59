"""Row fill and shared pixels of the two range-view row mappings on a PandaSet-layout root (issue 22).

For every frame's Pandar64 points: how many of the range view's rows hold a point, and how many
points share a pixel with a closer one (lost to the range image: the closest point wins), with
the uniform RangeNet++ pitch and with one row per laser of the beam table (nearest elevation).
The table alone: how many distinct rows its lasers fall in under the uniform pitch.

    .venv/bin/python scripts/pandaset_row_fill.py --root data/pandaset_synth --height 64 --width 1800
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    from pyfu_registry.data import pandaset
    from pyfu_registry.data.beam_tables import load_beam_table
    from pyfu_registry.geometry.pandaset_geometry import PANDASET_FORWARD_AXIS
    from pyfu_registry.geometry.spherical import spherical_projection

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--root", required=True, type=Path)
    parser.add_argument("--height", type=int, default=64)
    parser.add_argument("--width", type=int, default=1800)
    parser.add_argument("--fov-up", type=float, default=15.0)
    parser.add_argument("--fov-down", type=float, default=-25.0)
    parser.add_argument("--beam-table", default="pandar64")
    parser.add_argument("--max-frames", type=int, default=20, help="frames per sequence, spread evenly (default: 20)")
    args = parser.parse_args(argv)

    table = load_beam_table(args.beam_table)
    elevations = table.row_elevations_deg(args.height)
    fov = np.deg2rad(abs(args.fov_up) + abs(args.fov_down))
    uniform_rows = np.floor((1 - (np.deg2rad(np.asarray(elevations)) + np.deg2rad(abs(args.fov_down))) / fov)
                            * args.height).clip(0, args.height - 1)
    print(f"# {args.beam_table} thinned to {args.height} lasers: under the uniform pitch they fall in "
          f"{len(np.unique(uniform_rows))} distinct rows of {args.height} (up to "
          f"{np.bincount(uniform_rows.astype(int)).max()} lasers per row)")
    mappings = {"uniform pitch (RangeNet++)": None, f"per laser ({args.beam_table})": elevations}
    totals = {name: {"rows": [], "points": 0, "shared": 0} for name in mappings}
    sequences = sorted(p.name for p in args.root.iterdir() if (p / "lidar").is_dir())
    for seq in sequences:
        frames = pandaset.list_frames(args.root / seq)
        picks = np.unique(np.linspace(0, len(frames) - 1, min(args.max_frames, len(frames))).round().astype(int))
        for i in picks:
            points = pandaset.load_frame(args.root / seq, frames[i], camera=None, labels=False).points
            for name, rows in mappings.items():
                proj = spherical_projection(points[:, :3], points[:, 3], height=args.height, width=args.width,
                                            fov_up=args.fov_up, fov_down=args.fov_down,
                                            forward=PANDASET_FORWARD_AXIS, row_elevations_deg=rows)
                t = totals[name]
                t["rows"].append(int(proj.mask.any(axis=1).sum()))
                t["points"] += proj.num_points
                t["shared"] += proj.num_points - int(proj.mask.sum())
    frames_used = len(totals[next(iter(totals))]["rows"])
    print(f"# {args.root}: {len(sequences)} sequences, {frames_used} frames, {args.height}x{args.width} range view")
    print(f"{'row mapping':32s} {'rows filled (mean, min)':>24s} {'points sharing a pixel':>24s}")
    for name, t in totals.items():
        rows = np.asarray(t["rows"])
        filled = f"{rows.mean():.1f} / {args.height}, {rows.min()}"
        shared = f"{t['shared']} of {t['points']} ({100 * t['shared'] / max(t['points'], 1):.1f} %)"
        print(f"{name:32s} {filled:>24s} {shared:>24s}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
