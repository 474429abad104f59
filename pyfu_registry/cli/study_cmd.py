"""``pyfu study STUDY.yaml``: a table of recipe variants over seeds, stages reused between rows."""

from __future__ import annotations

import argparse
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
    parser.set_defaults(func=_study)


def _study(args: argparse.Namespace) -> int:
    from ..study import load_study, parse_seeds
    from ..study.runner import run_study

    seeds = parse_seeds(args.seeds) if args.seeds else None
    study = load_study(args.study, seeds=seeds, sets=args.overrides)
    from ..outputs import prepare_output_dir

    out = prepare_output_dir(args.out or Path("outputs") / "study" / study.name, "--out")
    store = prepare_output_dir(args.store, "--store") if args.store is not None else None
    record = run_study(study, out, store=store)
    if args.json:
        from ._common import print_json

        print_json(record.to_payload())
    else:
        print((out / "table.md").read_text(encoding="utf-8"), end="")
        print(f"\nstudy.json, table.md and study.png in {out}")
    return 0
