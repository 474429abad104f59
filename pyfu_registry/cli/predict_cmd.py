"""``pyfu predict RECIPE --checkpoint CKPT --out DIR``: SemanticKITTI-layout label files (+ pictures)."""

from __future__ import annotations

import argparse

from ..errors import PyfuError
from ._common import add_checkpoint_arguments, add_recipe_arguments, print_json, recipe_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "predict", help="write per-point predictions (DIR/sequences/XX/predictions/NNNNNN.label)",
        description="Points in the overlap take the fused kNN-refined label, all others the lidar "
        "backbone's kNN-refined label (also with --no-camera); labels are original ids (learning_map_inv).")
    add_recipe_arguments(parser)
    add_checkpoint_arguments(parser)
    parser.add_argument("--out", required=True, metavar="DIR", help="output folder")
    parser.add_argument("--pictures", action="store_true",
                        help="also write titled PNG pictures under DIR/pictures: camera image with the overlap crop "
                        "marked, ground truth / lidar only / fused on the range view, class legend")
    parser.add_argument("--max-pictures", type=int, default=8, metavar="N",
                        help="pictures of N scans spread over the split (default: 8)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    parser.set_defaults(func=_predict)


def _predict(args: argparse.Namespace) -> int:
    from ..predict import predict

    if args.batch_size < 1 or args.max_pictures < 0:
        raise PyfuError("--batch-size must be positive and --max-pictures not negative")
    recipe = recipe_from_args(args)
    summary = predict(recipe, args.checkpoint, args.out, split=args.split, pictures=args.pictures,
                      use_camera=not args.no_camera, max_pictures=args.max_pictures, batch_size=args.batch_size,
                      progress=not args.no_progress, accept_recipe_change=args.accept_recipe_change)
    if args.json:
        print_json(summary)
    else:
        print(f"wrote {summary['files']} prediction files ({summary['points']} points: {summary['fused']} fused, "
              f"{summary['lidar_fallback']} lidar fallback) under {args.out}"
              + (f"; {len(summary['pictures'])} pictures under {args.out}/pictures" if args.pictures else ""))
    return 0
