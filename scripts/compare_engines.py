"""Compare two versions of the training engine record by record on one recipe.

Trains the same recipe with the engine of a git revision (``--old``, default ``main``) and with
this checkout, then compares every stage's metrics records (timings, paths and fields the new
engine adds left out) and the final checkpoints' model tensors. Prints the differences; exit 1
if any. The default recipe validates only at the stages' ends: validation in the middle of a
stage drew from the training RNG in the old engine and no longer does (so its frequency cannot
change results), which changes runs that validate mid-stage.

    python scripts/compare_engines.py --old c3f5a36 [--recipe R.yaml]   # default: a tiny 3-stage recipe
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
VOLATILE = {"time", "samples_per_s", "frozen_s", "trainable_s", "frozen_s_per_step", "trainable_s_per_step",
            "fingerprint", "checkpoint", "source", "checked_against", "device"}  # timings, paths, new fields
TRAIN = ("from pyfu_registry.recipe import load_recipe; from pyfu_registry.train.engine import train; "
         "import sys; train(load_recipe(sys.argv[1]), out_dir=sys.argv[2])")


def tiny_recipe(root: Path, work: Path) -> Path:
    """A small lidar/camera/fusion recipe on a tiny synthetic set (written under ``work``)."""
    import yaml

    sys.path.insert(0, str(REPO / "tests"))
    from train_fixtures import tiny_recipe_data

    from pyfu_registry.data.synthetic import ScannerConfig, SynthConfig, write_dataset

    write_dataset(root, SynthConfig(sequences=("00", "08"), scans=6, seed=3,
                                    scanner=ScannerConfig(beams=16, columns=128), image_hw=(32, 96)))
    stages = [{"name": "lidar", "iterations": 7, "batch_size": 2, "checkpoint_every": 3, "flip": 0.5,
               "optimizer": {"name": "sgd", "lr": 0.01}},
              {"name": "camera", "iterations": 4, "batch_size": 2, "optimizer": {"name": "adam", "lr": 0.002}},
              {"name": "fusion", "iterations": 5, "batch_size": 2, "optimizer": {"name": "sgd", "lr": 0.01}}]
    data = tiny_recipe_data(root, work / "unused", stages, log_every=2)
    path = work / "recipe.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def export_revision(revision: str, into: Path) -> Path:
    archive = subprocess.run(["git", "-C", str(REPO), "archive", revision, "pyfu_registry"], check=True,
                             capture_output=True).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    return into


def run(code_root: Path, recipe: Path, out: Path) -> None:
    env = dict(os.environ, PYTHONPATH=str(code_root), OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    subprocess.run([sys.executable, "-c", TRAIN, str(recipe), str(out)], check=True, env=env, cwd=code_root)


def records(path: Path) -> list[dict]:
    out = []
    for line in path.read_text().splitlines():
        record = json.loads(line)
        out.append({k: v for k, v in record.items() if k not in VOLATILE})
    return out


def compare(old: Path, new: Path) -> list[str]:
    import torch

    problems = []
    for stage in sorted(p.name for p in old.iterdir() if p.is_dir()):
        a, b = records(old / stage / "metrics.jsonl"), records(new / stage / "metrics.jsonl")
        if len(a) != len(b):
            problems.append(f"{stage}: {len(a)} records vs {len(b)}")
        for i, (x, y) in enumerate(zip(a, b)):
            if x != y:
                keys = sorted(k for k in set(x) | set(y) if x.get(k) != y.get(k))
                problems.append(f"{stage} record {i} ({x.get('event')}): {keys}")
        ca = torch.load(old / stage / "checkpoint.pt", weights_only=True)["model"]
        cb = torch.load(new / stage / "checkpoint.pt", weights_only=True)["model"]
        differ = [k for k in ca if k not in cb or not torch.equal(ca[k], cb[k])]
        if differ or ca.keys() != cb.keys():
            problems.append(f"{stage}: {len(differ)} of {len(ca)} model tensors differ")
        print(f"{stage}: {len(a)} records, {len(ca)} tensors compared")
    return problems


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", default="main", help="git revision of the old engine (default: main)")
    parser.add_argument("--recipe", type=Path, help="recipe YAML (default: a tiny synthetic 3-stage recipe)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        recipe = args.recipe or tiny_recipe(work / "data", work)
        old_code = export_revision(args.old, work / "old")
        run(old_code, recipe, work / "out_old")
        run(REPO, recipe, work / "out_new")
        problems = compare(work / "out_old", work / "out_new")
    print("\n".join(problems) if problems else "identical: every record and every model tensor")
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
