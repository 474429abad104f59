"""``pyfu study STUDY.yaml``: a table of recipe variants over seeds, stages reused between rows."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "study", help="train a study's variants over seeds and write a mean ± std table with paired deltas",
        description="Trains every (seed, variant) of a study file, reusing finished stages from the study's stage "
        "store (OUT/stages/<fingerprint>/) when the training engine has one, evaluates the fused point mIoU on the "
        "overlap field of view (the lidar backbone's for a variant without fusion), and writes OUT/study.json, "
        "OUT/table.md and OUT/study.png. Rerunning continues where an interrupted study stopped.")
    parser.add_argument("study", type=Path, help="study YAML file (e.g. studies/table1_synthetic.yaml)")
    parser.add_argument("--out", type=Path, help="output folder (default: outputs/study/<study name>)")
    parser.add_argument("--store", type=Path, metavar="DIR",
                        help="stage store (default: OUT/stages); give two studies the same one to share their stages")
    parser.add_argument("--seeds", metavar="0,1,2", help="seeds to run instead of the study file's")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="recipe override applied to every variant last, e.g. --set train.threads=1 (repeatable)")
    parser.add_argument("--json", action="store_true", help="print study.json instead of the table")
    ray = parser.add_argument_group(
        "executor", "where the stage runs go: one after another in this process (local), or as Ray tasks, every "
        "stage whose upstream is done at once (ray; pip install -e \".[ray]\"; the stage store must be a folder "
        "every worker sees)")
    ray.add_argument("--executor", choices=("local", "ray"), default="local", help="default: local")
    ray.add_argument("--address", metavar="ADDR",
                     help="Ray cluster to join (host:port of `ray start --head`, or auto); default RAY_ADDRESS, "
                     "else a local cluster is started for the study")
    ray.add_argument("--cpus-per-run", type=float, default=1.0, metavar="C",
                     help="CPUs per stage task (its torch threads; default 1)")
    ray.add_argument("--gpus-per-run", type=float, default=0.0, metavar="G", help="GPUs per stage task (default 0)")
    ray.add_argument("--retries", type=int, default=2, metavar="N",
                     help="tries again a failed task, or one whose worker died, at most N times (default 2)")
    parser.set_defaults(func=_study)


def _ray_options(args: argparse.Namespace):
    """The Ray options of the command line (None for the local executor); bad combinations are bad input."""
    from ..errors import PyfuError

    if args.executor == "local":
        given = [flag for flag, value, default in (("--address", args.address, None), ("--cpus-per-run", args.cpus_per_run, 1.0),
                                                   ("--gpus-per-run", args.gpus_per_run, 0.0), ("--retries", args.retries, 2))
                 if value != default]
        if given:
            raise PyfuError(f"{', '.join(given)} apply to --executor ray only")
        return None
    from ..study.ray_executor import RayOptions, check_store, require_ray

    require_ray()
    if args.cpus_per_run <= 0 or args.gpus_per_run < 0 or args.retries < 0:
        raise PyfuError("--cpus-per-run must be > 0, --gpus-per-run and --retries >= 0")
    if args.store is not None:
        check_store(args.store)
    return RayOptions(args.address, args.cpus_per_run, args.gpus_per_run, args.retries)


def _study(args: argparse.Namespace) -> int:
    from ..study import load_study, parse_seeds
    from ..study.runner import StudyRunFailed, run_study

    ray = _ray_options(args)

    seeds = parse_seeds(args.seeds) if args.seeds else None
    study = load_study(args.study, seeds=seeds, sets=args.overrides)
    from ..outputs import prepare_output_dir

    out = prepare_output_dir(args.out or Path("outputs") / "study" / study.name, "--out")
    store = prepare_output_dir(args.store, "--store") if args.store is not None else None
    if ray is not None and store is None:
        store = (out / "stages").resolve()  # absolute: every Ray worker must find the same folder
    try:
        record = run_study(study, out, store=store, ray=ray)
    except StudyRunFailed as failed:
        print(f"pyfu: error: {failed}", file=sys.stderr)
        return 1
    if args.json:
        from ._common import print_json

        print_json(record.to_payload())
    else:
        print((out / "table.md").read_text(encoding="utf-8"), end="")
        print(f"\nstudy.json, table.md and study.png in {out}")
    return 0
