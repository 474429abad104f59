"""``pyfu eval RECIPE --checkpoint CKPT``: mIoU on the overlap FoV, fused and lidar-only."""

from __future__ import annotations

import argparse

from ..errors import PyfuError
from ._common import add_checkpoint_arguments, add_recipe_arguments, print_json, recipe_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "eval", help="mIoU / per-class IoU of a checkpoint on the overlap field of view",
        description="Range-view pixels inside the overlap crop, the points (after kNN post-processing) of the "
        "overlap crop in the camera FoV, and every point in the camera FoV; the fused prediction and the lidar "
        "backbone's fallback in the same run, each figure named with the area it counts.")
    add_recipe_arguments(parser)
    add_checkpoint_arguments(parser)
    parser.add_argument("--max-batches", type=int, metavar="N", help="evaluate the first N batches only")
    parser.add_argument("--no-knn", action="store_true", help="per-point labels from the pixel only (no kNN)")
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.set_defaults(func=_eval)


def _eval(args: argparse.Namespace) -> int:
    from ..evaluate import evaluate, format_report

    if args.batch_size < 1 or (args.max_batches is not None and args.max_batches < 1):
        raise PyfuError("--batch-size and --max-batches must be positive")
    recipe = recipe_from_args(args)
    report = evaluate(recipe, args.checkpoint, split=args.split, batch_size=args.batch_size, knn=not args.no_knn,
                      max_batches=args.max_batches, use_camera=not args.no_camera,
                      progress=not args.no_progress, accept_recipe_change=args.accept_recipe_change)
    if args.json:
        print_json(report)
    else:
        print(format_report(report))
    return 0
