"""What the checkpoint digest costs on save and load, for the paper model's fusion-stage checkpoint.

Builds the paper model (random weights), a checkpoint payload as the engine writes it (the model
state plus Adam's two moment buffers per parameter), and times in the same run, round robin:

* save: ``torch.save`` alone vs :func:`save_checkpoint` (digest + fsync + rename),
* load: ``torch.load(weights_only=True)`` alone vs :func:`load_checkpoint` (the same + digest check),
* the digest itself (:func:`payload_digest`).

    .venv/bin/python benchmarks/bench_checkpoint_digest.py [--recipe R] [--runs 3] [--dir DIR]

Timings move with the machine's load; compare the two sides of one run, not runs of different days.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import torch

from pyfu_registry import build_model, load_recipe
from pyfu_registry.train.checkpoint import load_checkpoint, payload_digest, save_checkpoint

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RECIPE = ROOT / "recipes" / "paper" / "semantic_kitti_pfb_pfh_brb_bb.yaml"


def payload_of(recipe_path: Path) -> dict:
    """A fusion-stage-like payload: model state and Adam moments (exp_avg, exp_avg_sq) per parameter."""
    model = build_model(load_recipe(recipe_path))
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    moments = {i: {"step": torch.tensor(100.0), "exp_avg": torch.randn_like(p), "exp_avg_sq": torch.rand_like(p)}
               for i, p in enumerate(model.parameters())}
    return {"model": state, "optimizer": {"state": moments, "param_groups": [{"lr": 0.01, "params": list(moments)}]},
            "iteration": 100, "stage": "fusion", "complete": True}


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", type=Path, default=DEFAULT_RECIPE)
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--dir", type=Path, default=None, help="where to write (default: a temporary folder)")
    args = parser.parse_args()
    payload = payload_of(args.recipe)
    tensors = [v for v in payload["model"].values()] + [t for s in payload["optimizer"]["state"].values()
                                                        for t in s.values()]
    size = sum(t.numel() * t.element_size() for t in tensors)
    print(f"recipe {args.recipe.name}: {len(payload['model'])} model tensors, payload {size / 2**20:.0f} MiB "
          f"(model + Adam moments), torch {torch.__version__}, {os.cpu_count()} CPUs, "
          f"load {os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory(dir=args.dir) as folder:
        plain, guarded = Path(folder) / "plain.pt", Path(folder) / "checkpoint.pt"
        rows: dict[str, list[float]] = {k: [] for k in ("torch.save", "save_checkpoint", "torch.load",
                                                        "load_checkpoint", "payload_digest")}
        save_checkpoint(guarded, payload)
        torch.load(guarded, map_location="cpu", weights_only=True)  # the file in the page cache for both sides
        sides = {
            "torch.save": lambda: torch.save(payload, plain),
            "save_checkpoint": lambda: save_checkpoint(guarded, payload),
            "torch.load": lambda: torch.load(guarded, map_location="cpu", weights_only=True),
            "load_checkpoint": lambda: load_checkpoint(guarded),
            "payload_digest": lambda: payload_digest(payload),
        }
        for run in range(args.runs):  # round robin, the order reversed every other round
            for name in (list(sides) if run % 2 == 0 else list(reversed(sides))):
                rows[name].append(timed(sides[name]))
    median = {k: statistics.median(v) for k, v in rows.items()}
    for name, value in median.items():
        print(f"{name:16} {value * 1000:9.1f} ms  (median of {args.runs}; {size / 2**20 / value:7.0f} MiB/s)")
    print(f"save: +{(median['save_checkpoint'] / median['torch.save'] - 1) * 100:.0f}% over torch.save "
          f"(digest {median['payload_digest'] * 1000:.0f} ms + fsync)")
    print(f"load: +{(median['load_checkpoint'] / median['torch.load'] - 1) * 100:.0f}% over torch.load")


if __name__ == "__main__":
    main()
