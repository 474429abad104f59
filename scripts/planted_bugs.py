#!/usr/bin/env python
"""Plant the bugs that issue 14's weak-spot tests are meant to catch, one at a time, in a scratch
copy of the tree, and check that the named tests fail on each (and pass without it).

The mutation script (``scripts/mutation.py``) scores whole modules; the training-engine and
evaluation weak spots sit behind tests that train models, too slow to run per mutant on two
cores. Here each plant is one hand-written, plausible bug with the tests that must catch it.

    .venv/bin/python scripts/planted_bugs.py [--list] [NAME ...]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from mutation import copy_tree  # noqa: E402 - the same copy of the working tree

WEAK = "tests/test_weak_spots_training.py::test_{}"
EVAL = "tests/test_weak_spots_evaluation.py::test_{}"
PARTS = "tests/test_unit_training_parts.py::test_{}"


@dataclass(frozen=True)
class Plant:
    """A bug: in ``source``, ``old`` (exactly once) becomes ``new``; ``tests`` must fail."""

    source: str
    old: str
    new: str
    tests: tuple[str, ...]
    what: str


PLANTS: dict[str, Plant] = {
    # Issue 19: a training parameter read and then ignored, augmentation right in one path only.
    "poly-power-ignored": Plant(
        "pyfu_registry/train/engine.py", "PolySchedule(optimizer, max_iterations, cfg.optimizer.poly_power)",
        "PolySchedule(optimizer, max_iterations)", (PARTS.format("the_recipes_power_and_optimizer_settings_reach_the_engine"),),
        "the recipe's poly_power is read and then ignored (the default 0.9 schedules the rate)"),
    "training-not-augmented": Plant(
        "pyfu_registry/train/engine.py", '"train", stage.purpose, augment_options(cfg))', '"train", stage.purpose, None)',
        (PARTS.format("the_stages_augmentation_reaches_its_training_batches_and_never_validation"),),
        "the training split is built without the stage's flip and crop"),
    "validation-augmented": Plant(
        "pyfu_registry/train/engine.py", '"valid", stage.purpose, None)', '"valid", stage.purpose, augment_options(self.config))',
        (PARTS.format("the_stages_augmentation_reaches_its_training_batches_and_never_validation"),),
        "validation is flipped and cropped like training"),
    "frozen-check-off": Plant(
        "pyfu_registry/train/engine.py", "changed = [m for m, d in {**reference, **initial}.items() if now.get(m) != d]",
        "changed = []", (WEAK.format("frozen_module_that_moves_during_fusion_is_named"),),
        "the frozen-module check never reports a change"),
    "resume-skip-lost": Plant(
        "pyfu_registry/train/data_feed.py", "return iter(indices[self.skip:])", "return iter(indices)",
        (WEAK.format("resume_in_the_middle_of_an_epoch_matches_an_uninterrupted_run"),),
        "a mid-epoch resume replays the samples already seen"),
    "unfinished-handover": Plant(
        "pyfu_registry/train/handover.py", 'if not payload.get("complete", False):', "if False:",
        (WEAK.format("unfinished_previous_stage_is_refused_as_hand_over"),),
        "an unfinished previous stage is accepted as hand-over"),
    "save-not-atomic": Plant(
        "pyfu_registry/train/checkpoint.py", "torch.save(dict(payload, format=FORMAT), handle)",
        "torch.save(dict(payload, format=FORMAT), str(path))",
        (WEAK.format("save_that_fails_halfway_keeps_the_old_checkpoint_and_no_temporary_file"),),
        "the checkpoint is written in place instead of through a temporary file"),
    "strict-load-off": Plant(
        "pyfu_registry/train/checkpoint.py", "if strict and (unexpected or shape or missing):", "if False:",
        (WEAK.format("shape_mismatch_through_pyfu_eval_exits_2_naming_the_key"),),
        "a checkpoint that does not fit loads anyway"),
    "crop-edge-inclusive": Plant(
        "pyfu_registry/inference.py", "(px < crop.left + crop.width)", "(px <= crop.left + crop.width)",
        (EVAL.format("constant_model_eval_without_knn_selects_crop_pixels_and_fov_points"),
         EVAL.format("constant_model_predict_labels_are_known_exactly"), EVAL.format("point_in_crop_is_half_open")),
        "points one column right of the overlap crop count as inside it"),
    "farthest-point-wins": Plant(
        "pyfu_registry/inference.py", 'reduce="amin"', 'reduce="amax"',
        (EVAL.format("constant_model_eval_ious_with_knn_are_known_exactly"),
         EVAL.format("the_range_image_for_knn_is_the_projections")),
        "the range image for kNN keeps the farthest point of a pixel instead of the closest"),
}


def run_tests(work: Path, tests: tuple[str, ...]) -> tuple[bool, float]:
    """Whether the tests pass in ``work``, and how long they took."""
    start = time.monotonic()
    env = {**os.environ, "PYTHONPATH": str(work)}  # the copy's pyfu_registry, not the installed tree's
    done = subprocess.run([sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider", *tests], cwd=work,
                          capture_output=True, text=True, env=env)
    return done.returncode == 0, time.monotonic() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("plants", nargs="*", help=f"plants to try (default: all): {', '.join(PLANTS)}")
    parser.add_argument("--list", action="store_true", help="print the plants and their tests")
    parser.add_argument("--scratch", type=Path, default=Path("/tmp/pyfu-planted"), help="where the copy goes")
    args = parser.parse_args(argv)
    if args.list:
        for name, plant in PLANTS.items():
            print(f"{name:22s} {plant.source}: {plant.what}\n{'':22s} tests: {' '.join(plant.tests)}")
        return 0
    unknown = [p for p in args.plants if p not in PLANTS]
    if unknown:
        parser.error(f"unknown plant(s) {unknown}; choose from {list(PLANTS)}")
    copy_tree(args.scratch)
    caught = 0
    chosen = args.plants or list(PLANTS)
    for name in chosen:
        plant = PLANTS[name]
        path = args.scratch / plant.source
        original = path.read_text()
        if original.count(plant.old) != 1:
            print(f"{name:22s} STALE: {plant.old!r} is not in {plant.source} exactly once")
            continue
        clean, clean_s = run_tests(args.scratch, plant.tests)
        path.write_text(original.replace(plant.old, plant.new))
        try:
            planted, planted_s = run_tests(args.scratch, plant.tests)
        finally:
            path.write_text(original)
        verdict = "CAUGHT" if clean and not planted else ("TESTS FAIL WITHOUT THE BUG" if not clean else "MISSED")
        caught += verdict == "CAUGHT"
        print(f"{name:22s} {verdict:8s} ({plant.what}; clean {clean_s:.0f} s, planted {planted_s:.0f} s)", flush=True)
    print(f"{caught}/{len(chosen)} planted bugs caught")
    return 0 if caught == len(chosen) else 1


if __name__ == "__main__":
    sys.exit(main())
