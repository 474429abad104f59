"""``pyfu train RECIPE``: run the recipe's training stages (also under ``torchrun``)."""

from __future__ import annotations

import argparse
import os

from ..errors import PyfuError
from ._common import add_guard_argument, add_recipe_arguments, format_table, print_json, recipe_from_args


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train", help="train the recipe's stages (lidar, camera, fusion)",
        description="Run the recipe's train.stages in order, each starting from the previous stage's "
        "checkpoint. Distributed: torchrun --nproc_per_node=N -m pyfu_registry.cli train RECIPE "
        "(each stage's batch_size is per process: the effective batch is N times larger). "
        "Ctrl-C or SIGTERM finishes the current step and writes a checkpoint (a second one exits at once); "
        "continue with --resume.")
    add_recipe_arguments(parser)
    parser.add_argument("--stages", metavar="A,B", help="run only these stages (comma-separated, recipe order)")
    parser.add_argument("--resume", action="store_true",
                        help="continue unfinished stages from their checkpoints and skip finished ones; refused "
                        "(exit 2, listing the changed recipe paths) when the recipe changed what determines a "
                        "stage's result (its fingerprint)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the checkpoints of an earlier run in the output folder (without it a fresh "
                        "run refuses a stage folder that holds a checkpoint); nothing is replaced before the "
                        "stage's inputs were read")
    parser.add_argument("--out", metavar="DIR", help="output folder (overrides train.out_dir)")
    parser.add_argument("--stop-after", type=int, metavar="N",
                        help="stop after N iterations of this run, with a checkpoint (continue with --resume)")
    parser.add_argument("--json", action="store_true", help="print the stage results as JSON")
    add_guard_argument(parser)
    parser.set_defaults(func=_train)


def _train(args: argparse.Namespace) -> int:
    from ..train.engine import parse_stage_list, train

    if args.stop_after is not None and args.stop_after < 1:
        raise PyfuError("--stop-after must be a positive number of iterations")
    recipe = recipe_from_args(args)
    results = train(recipe, stages=parse_stage_list(args.stages), resume=args.resume, out_dir=args.out,
                    stop_after=args.stop_after, overwrite=args.overwrite)
    if int(os.environ.get("RANK", "0")) != 0:
        return 0
    rows = [{"stage": r.name, "complete": r.complete, "skipped": r.skipped, "iterations": r.iterations,
             "max_iterations": r.max_iterations, "valid_miou": r.valid.get("miou"), "valid_area": r.valid.get("area"),
             "valid_miou_by_area": {a: p["miou"] for a, p in r.valid.get("areas", {}).items()},
             "samples_per_s": round(r.samples_per_s, 2), "checkpoint": str(r.checkpoint),
             "fingerprint": r.fingerprint.digest if r.fingerprint else None} for r in results]
    if args.json:
        print_json(rows)
    else:
        print(format_table(["stage", "iterations", "valid mIoU (%), measured on", "samples/s", "checkpoint"], [
            [r["stage"], f"{r['iterations']}/{r['max_iterations']}" + ("" if r["complete"] else " (stopped)"),
             _valid_cell(r), r["samples_per_s"], r["checkpoint"]] for r in rows]))
        print("(each stage's own prediction: lidar on the full range view and on the overlap crop, camera on the "
              "camera image, fusion on the overlap crop; `pyfu eval` measures fused and lidar on the overlap crop)")
    return 0


def _valid_cell(row: dict) -> str:
    """``30.2 full range view / 24.0 overlap crop``; ``-`` for a stage without validation."""
    if row["valid_miou"] is None:
        return "-"
    by_area = row["valid_miou_by_area"] or {row["valid_area"] or "area not recorded": row["valid_miou"]}
    return " / ".join(f"{100 * value:.1f} {area}" for area, value in by_area.items())
