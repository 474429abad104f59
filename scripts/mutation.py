#!/usr/bin/env python
"""Mutation testing of the core modules with mutmut, one module at a time, within a time budget.

Each target names a source file, optionally the functions of it that matter (the engine's
hand-over/resume, evaluate's pixel/point selection), and the test files that cover it. The
script copies the working tree to a scratch folder (the real tree is never mutated), writes a
mutmut configuration for the target there, runs mutmut with only those tests, and prints the
kill score. Equivalent mutants (listed in ``scripts/mutation_equivalent.txt`` with a reason)
are left out of the score. Not part of CI: a module takes minutes.

    .venv/bin/python scripts/mutation.py --list
    OMP_NUM_THREADS=1 .venv/bin/python scripts/mutation.py metrics freeze --budget-s 600
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
EQUIVALENT = REPO / "scripts" / "mutation_equivalent.txt"
# The edge-case tests of tests/test_weak_spots_evaluation.py that need no training.
EDGES = "tests/test_weak_spots_evaluation.py::test_{}"
TRAINING = ("tests/test_train_resume.py", "tests/test_train_stages.py", "tests/test_weak_spots_training.py")
# Freezing and checkpoint helpers by hand, in seconds: the mutation runs of freeze and checkpoint
# use these (plus a few training-free tests) instead of the training tests, which train models.
UNIT = "tests/test_unit_freeze_checkpoint.py"
# The fusion-block and head plugins: their layers by hand (no forward) first, then the wiring and paper tests.
PLUGIN_TESTS = ("tests/test_unit_plugin_builds.py", "tests/test_graph_wiring.py", "tests/test_paper_fidelity.py")


# Source folders installed under another name (pyproject.toml's package-dir): mutmut names a mutant
# by its path, so the scratch copy holds the folder under the import name as well.
PACKAGE_DIRS = {"plugins": "pyfu_plugins"}


@dataclass(frozen=True)
class Target:
    """A module to mutate: its file, the functions to mutate (all when empty) and the tests that cover it."""

    source: str
    tests: tuple[str, ...]
    functions: tuple[str, ...] = ()

    @property
    def package_source(self) -> str:
        """The file's path under its import name: ``plugins/`` is installed as ``pyfu_plugins``."""
        top, _, rest = self.source.partition("/")
        return f"{PACKAGE_DIRS.get(top, top)}/{rest}"

    @property
    def module(self) -> str:
        """The dotted module name mutmut puts in front of its mutants (a package's ``__init__`` is the package)."""
        return self.package_source.removesuffix(".py").removesuffix("/__init__").replace("/", ".")

    def mutant_patterns(self) -> list[str]:
        """mutmut name patterns (fnmatch) of the mutants to run; methods are named ``xǁClassǁmethod``,
        and a capitalised entry of ``functions`` names a whole class."""
        if not self.functions:
            return [f"{self.module}.*"]
        return [f"{self.module}.xǁ{name}ǁ*" if name[0].isupper() else f"{self.module}.x*{name}__mutmut_*"
                for name in self.functions]


TARGETS: dict[str, Target] = {
    "spherical": Target("pyfu_registry/geometry/spherical.py",
                        ("tests/test_geometry_spherical.py", "tests/test_weak_spots_geometry.py",
                         EDGES.format("duplicate_points_winner_is_the_references"))),
    "camera": Target("pyfu_registry/geometry/camera.py",
                     ("tests/test_geometry_camera.py", "tests/test_weak_spots_camera.py")),
    "postprocess": Target("pyfu_registry/postprocess.py",
                          ("tests/test_postprocess.py", "tests/test_weak_spots_metrics.py",
                           EDGES.format("knn_empty_neighbour_pixels_do_not_vote"))),
    "metrics": Target("pyfu_registry/metrics.py",
                      ("tests/test_metrics.py", "tests/test_weak_spots_metrics.py",
                       EDGES.format("confusion_matrix_refuses_ids_out_of_range_with_a_message"))),
    "loader": Target("pyfu_registry/recipe/loader.py",
                     ("tests/test_unit_recipe_loader.py", "tests/test_recipe_loading.py", "tests/test_weak_spots_recipes.py",
                      "tests/test_recipe_holes.py", "tests/test_messages_and_plan.py")),
    "registry": Target("pyfu_registry/registry.py",
                       ("tests/test_unit_registry.py", "tests/test_registry.py", "tests/test_registry_names.py",
                        "tests/test_weak_spots_recipes.py")),
    "checkpoint": Target("pyfu_registry/train/checkpoint.py",
                         (UNIT, "tests/test_train_resume.py::test_checkpoint_holds_only_tensors_and_primitives",
                          "tests/test_train_resume.py::test_rng_round_trip",
                          "tests/test_weak_spots_training.py::test_save_that_fails_halfway_keeps_the_old_checkpoint_and_no_temporary_file")),
    "freeze": Target("pyfu_registry/train/freeze.py",
                     (UNIT, "tests/test_train_stages.py::test_freeze_excludes_modules_from_grad_optimizer_and_train_mode")),
    # The hand-over and resume logic moved out of engine.py with issue 9 (handover.py, the stage's
    # files in stage_files.py since issue 21, data_feed.py's ResumableSampler): hand-computed unit
    # tests first, then one training test each.
    "handover": Target("pyfu_registry/train/handover.py",
                       ("tests/test_unit_handover.py",
                        "tests/test_weak_spots_training.py::test_unfinished_previous_stage_is_refused_as_hand_over")),
    "stage_files": Target("pyfu_registry/train/stage_files.py",
                     ("tests/test_unit_resume.py",
                      "tests/test_weak_spots_training.py::test_resume_in_the_middle_of_an_epoch_matches_an_uninterrupted_run")),
    "sampler": Target("pyfu_registry/train/data_feed.py",
                      ("tests/test_unit_sampler.py",
                       "tests/test_weak_spots_training.py::test_resume_in_the_middle_of_an_epoch_matches_an_uninterrupted_run"),
                      ("ResumableSampler",)),
    # The pixel and point selection of inference: hand-computed tests, seconds per mutant.
    # predict_scans itself runs behind trained checkpoints (the constant-model tests of
    # tests/test_weak_spots_evaluation.py, checked against planted bugs by scripts/planted_bugs.py).
    "selection": Target("pyfu_registry/inference.py",
                        (EDGES.format("point_in_crop_is_half_open"), EDGES.format("the_range_image_for_knn_is_the_projections"),
                         EDGES.format("points_without_range_claim_no_pixel_and_near_points_count")),
                        ("projected_range", "point_in_crop")),
    # The assembled graph's wiring (issue 19): the dependency tests first, then the plan's.
    "graph_modules": Target("pyfu_registry/graph/modules.py",
                            ("tests/test_unit_graph_modules.py", "tests/test_graph_wiring.py", "tests/test_messages_and_plan.py")),
    "graph_validate": Target("pyfu_registry/graph/validate.py",
                             ("tests/test_validation_messages.py", "tests/test_graph_validation.py",
                              "tests/test_messages_and_plan.py", "tests/test_paper_fidelity.py")),
    "resample": Target("pyfu_registry/geometry/resample.py",
                       ("tests/test_unit_resample.py", "tests/test_specs_and_resample.py", "tests/test_geometry_camera.py",
                        "tests/test_graph_wiring.py")),
    # Issue 19: every core module, each with the tests that exercise it (hand-computed and
    # constant-model tests first; training only where the module is the engine's).
    "graph_assemble": Target("pyfu_registry/graph/assemble.py",
                             ("tests/test_unit_assemble.py", "tests/test_graph_wiring.py", "tests/test_paper_fidelity.py", "tests/test_guard_runtime.py::test_guards_cover_every_plugin_module_with_its_plan_spec")),
    "graph_guard": Target("pyfu_registry/graph/guard.py",
                          ("tests/test_guard_runtime.py::test_first_mode_checks_once_per_input_size",
                           "tests/test_guard_runtime.py::test_always_mode_checks_every_call",
                           "tests/test_guard_runtime.py::test_the_guard_stays_out_of_tracing_and_export",
                           "tests/test_guard_runtime.py::test_guards_cover_every_plugin_module_with_its_plan_spec",
                           "tests/test_unit_guard.py",
                           "tests/test_promises.py::test_the_guard_*", "tests/test_promises.py::test_first_nonfinite_*")),
    "graph_summary": Target("pyfu_registry/graph/summary.py",
                            ("tests/test_graph_summary.py", "tests/test_paper_fidelity.py", "tests/test_messages_and_plan.py")),
    "contracts": Target("pyfu_registry/contracts.py",
                        ("tests/test_unit_contracts.py", "tests/test_promises.py::test_the_guard_*",
                         "tests/test_guard_runtime.py::test_first_mode_checks_once_per_input_size")),
    "specs": Target("pyfu_registry/specs.py",
                    ("tests/test_unit_contracts.py", "tests/test_specs_and_resample.py", "tests/test_graph_validation.py")),
    "conformance_checks": Target("pyfu_registry/conformance/checks.py",
                                 ("tests/test_unit_conformance_checks.py", "tests/test_conformance.py", "tests/test_promises.py::test_the_kit_*")),
    "conformance_inputs": Target("pyfu_registry/conformance/inputs.py",
                                 ("tests/test_unit_conformance_inputs.py", "tests/test_conformance.py")),
    "conformance_report": Target("pyfu_registry/conformance/report.py",
                                 ("tests/test_unit_reports_and_records.py", "tests/test_conformance.py")),
    "conformance_kit": Target("pyfu_registry/conformance/__init__.py",
                              ("tests/test_unit_conformance_kit.py", "tests/test_conformance.py")),
    "conformance_loggers": Target("pyfu_registry/conformance/logger_checks.py",
                                  ("tests/test_unit_conformance_kit.py", "tests/test_train_loggers.py")),
    "conformance_pytest": Target("pyfu_registry/conformance/pytest_plugin.py",
                                 ("tests/test_unit_pytest_plugin.py", "tests/test_conformance.py::test_*pytest*",
                                  "tests/test_conformance.py::test_option_*", "tests/test_conformance.py::test_unknown_selection_*",
                                  "tests/test_conformance.py::test_the_fixture_*")),
    "conformance_select": Target("pyfu_registry/conformance/select.py",
                                 ("tests/test_unit_select.py", "tests/test_conformance.py")),
    "fingerprint": Target("pyfu_registry/train/fingerprint.py",
                          ("tests/test_unit_fingerprint.py", "tests/test_train_fingerprint.py", "tests/test_unit_resume.py",
                           "tests/test_checkpoint_integrity.py::test_*recipe*")),
    "schedule": Target("pyfu_registry/train/schedule.py",
                       ("tests/test_unit_training_parts.py::test_poly_*", "tests/test_train_resume.py::test_poly_schedule_per_iteration")),
    "losses": Target("pyfu_registry/train/losses.py",
                     ("tests/test_unit_training_parts.py::test_label_*", "tests/test_unit_training_parts.py::test_weighted_*",
                      "tests/test_unit_training_parts.py::test_the_class_weight_*",
                      "tests/test_unit_training_parts.py::test_the_loss_*",
                      "tests/test_train_resume.py::test_class_weights_log_frequency_and_cache",
                      "tests/test_train_resume.py::test_weighted_cross_entropy_ignores_class_zero",
                      "tests/test_data_digest.py::test_an_edited_class_weight_cache_is_counted_again")),
    "optimizer": Target("pyfu_registry/train/optimizer.py",
                        ("tests/test_unit_training_parts.py::test_sgd_*", "tests/test_unit_training_parts.py::test_the_camera_*")),
    "stages": Target("pyfu_registry/train/stages.py",
                     ("tests/test_unit_stages.py", "tests/test_unit_training_parts.py::test_what_*", "tests/test_unit_training_parts.py::test_a_lidar_*",
                      "tests/test_unit_handover.py")),
    "callbacks": Target("pyfu_registry/train/callbacks.py",
                        ("tests/test_unit_callbacks.py", "tests/test_train_stages.py", "tests/test_train_resume.py")),
    "interrupt": Target("pyfu_registry/train/interrupt.py", ("tests/test_unit_interrupt.py",)),
    "study_plan": Target("pyfu_registry/study/plan.py", ("tests/test_unit_study_plan.py", "tests/test_study_run.py")),
    "study_schema": Target("pyfu_registry/study/schema.py", ("tests/test_study_schema.py",)),
    "study_records": Target("pyfu_registry/study/records.py",
                            ("tests/test_unit_reports_and_records.py",
                             "tests/test_study_run.py::test_interrupted_study_continues_without_retraining")),
    "study_report": Target("pyfu_registry/study/report.py", ("tests/test_unit_study_report.py",)),
    "study_runner": Target("pyfu_registry/study/runner.py", ("tests/test_unit_study_runner.py", "tests/test_study_run.py")),
    # The driver on a scripted stand-in of Ray's API, then the plan and the option checks; the
    # tests that start a local Ray cluster (a minute each) are left out of the mutation run.
    "study_ray": Target("pyfu_registry/study/ray_executor.py",
                        ("tests/test_unit_ray_driver.py", "tests/test_study_ray.py::test_the_plan_*",
                         "tests/test_study_ray.py::test_ray_options_*", "tests/test_study_ray.py::test_without_ray_*")),
    # The flow on a stand-in exporter and runtime, then one real export; the other real exports
    # (tests/test_export_onnx.py, half a minute each) are left out: every survivor ran them.
    "export": Target("pyfu_registry/export.py", ("tests/test_unit_export.py", "tests/test_unit_export_flow.py",
                                                 "tests/test_export_onnx.py::test_cli_no_camera_json",
                                                 "tests/test_guarded_writes.py::test_export_*")),
    "spec_cache": Target("pyfu_registry/spec_cache.py", ("tests/test_spec_cache.py",)),
    "transforms": Target("pyfu_registry/data/transforms.py", ("tests/test_transforms.py", "tests/test_unit_transforms.py")),
    "datasets": Target("pyfu_registry/data/datasets.py",
                       ("tests/test_unit_datasets.py", "tests/test_unit_dataset_samples.py", "tests/test_data_datasets.py",
                        "tests/test_data_bad_files.py", "tests/test_data_pandaset.py", "tests/test_transforms.py",
                        "tests/test_data_kitti_semantic.py")),
    "irb": Target("plugins/fusion/irb.py", PLUGIN_TESTS),
    "brb_bb": Target("plugins/fusion/brb_bb.py", PLUGIN_TESTS),
    "pyramid_fusion": Target("plugins/heads/pyramid_fusion.py", PLUGIN_TESTS),
    "lidar_semantic": Target("plugins/heads/lidar_semantic.py", PLUGIN_TESTS),
}

STATUS_LINE = re.compile(r"^\s+(\S+__mutmut_\d+): (.+)$")
# mutmut's verdicts; "no tests" means no selected test reaches the function (a survivor too).
KILLED = {"killed", "timeout", "segfault", "caught by type check"}
NOT_RUN = {"not checked", "skipped", "suspicious", "check was interrupted by user"}


@dataclass
class Score:
    name: str
    statuses: dict[str, str] = field(default_factory=dict)
    equivalent: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    work: Path | None = None

    def counted(self) -> dict[str, str]:
        return {m: s for m, s in self.statuses.items() if m not in self.equivalent and s not in NOT_RUN}

    @property
    def killed(self) -> int:
        return sum(s in KILLED for s in self.counted().values())

    @property
    def survivors(self) -> list[str]:
        return sorted(m for m, s in self.counted().items() if s not in KILLED)

    @property
    def percent(self) -> float:
        total = len(self.counted())
        return 100.0 * self.killed / total if total else 0.0

    def line(self) -> str:
        not_run = sum(s in NOT_RUN for s in self.statuses.values())
        return (f"{self.name:12s} {self.killed:4d}/{len(self.counted()):<4d} killed  {self.percent:5.1f} %   "
                f"{len(self.equivalent):3d} equivalent  {not_run:3d} not run   {self.seconds:6.0f} s")


def load_equivalent(path: Path = EQUIVALENT) -> dict[str, str]:
    """``mutant_name  reason`` per line (``#`` starts a comment line)."""
    equivalent: dict[str, str] = {}
    if path.is_file():
        for raw in path.read_text().splitlines():
            line = raw.strip()
            if line and not line.startswith("#"):
                name, _, reason = line.partition(" ")
                equivalent[name] = reason.strip()
    return equivalent


def copy_tree(destination: Path, revision: str | None = None) -> None:
    """Copy the working tree's tracked and untracked (not ignored) files, or commit ``revision``, to ``destination``."""
    if destination.exists():
        shutil.rmtree(destination)
    destination.mkdir(parents=True)
    if revision:
        archive = subprocess.run(["git", "-C", str(REPO), "archive", revision], check=True, capture_output=True)
        subprocess.run(["tar", "-x", "-C", str(destination)], input=archive.stdout, check=True)
        return
    listed = subprocess.run(["git", "-C", str(REPO), "ls-files", "-co", "--exclude-standard", "-z"],
                            check=True, capture_output=True).stdout.decode().split("\0")
    for name in filter(None, listed):
        source = REPO / name
        if source.is_file():
            (destination / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, destination / name)


def expand_tests(patterns: tuple[str, ...], root: Path = REPO) -> list[str]:
    """Test files (globs allowed) and node ids (``file::test``, the test's name a glob too) that exist under ``root``."""
    from fnmatch import fnmatch

    found = set()
    for pattern in patterns:
        path, sep, node = pattern.partition("::")
        for file in root.glob(path):
            rel = str(file.relative_to(root))
            if "*" not in node:
                found.add(rel + sep + node)
                continue
            names = re.findall(r"^def (test_\w+)", file.read_text(encoding="utf-8"), flags=re.MULTILINE)
            found |= {f"{rel}::{name}" for name in names if fnmatch(name, node)}
    return sorted(found)


def write_config(work: Path, target: Target, debug: bool) -> None:
    """mutmut reads ``[mutmut]`` from setup.cfg when pyproject.toml has no ``[tool.mutmut]``."""
    top = target.package_source.split("/")[0]
    if top != target.source.split("/")[0]:  # e.g. plugins/ imported as pyfu_plugins: mutate it under that name
        shutil.copytree(work / target.source.split("/")[0], work / top, dirs_exist_ok=True)
    copied = [d for d in ("pyfu_registry", "pyfu_plugins", "recipes", "studies", "plugins", "benchmarks", "docs", "README.md")
              if d != top and (work / d).exists()]
    lines = ["[mutmut]", f"source_paths = {top}", f"only_mutate = {target.package_source}",
             "also_copy =", *[f"    {d}" for d in copied],
             "pytest_add_cli_args_test_selection ="]
    lines += [f"    {test}" for test in expand_tests(target.tests, work)]
    lines += ["pytest_add_cli_args =", "    -p", "    no:cacheprovider", "    -q",
              # A mutant's wall-clock limit is (its tests' time + constant) x multiplier: the constant
              # covers what a forked child does first and the stats run had done already (importing
              # matplotlib for a study's picture, a session fixture), so a timeout is a real hang.
              "timeout_multiplier = 5.0", "timeout_constant = 15.0",
              # Each mutant's worker forks from a server that only imported and collected: forked
              # from mutmut's own process (which ran the whole suite for its stats, torch threads
              # and all), workers hung on a lock inherited locked, and every hang read as a kill.
              "process_isolation = forkserver", f"debug = {str(debug).lower()}"]
    (work / "setup.cfg").write_text("\n".join(lines) + "\n")


def mutmut(work: Path, *args: str, timeout: float | None = None, tests: tuple[str, ...] = ()
           ) -> subprocess.CompletedProcess | None:
    """Run mutmut in ``work``; past ``timeout`` it gets SIGINT (mutmut then stops and keeps its results).
    ``tests`` (the target's patterns) set the order its tests run in (tests/conftest.py's ``PYFU_TEST_ORDER``)."""
    command = [sys.executable, "-m", "mutmut", *args]
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1"),
           "MKL_NUM_THREADS": os.environ.get("MKL_NUM_THREADS", "1"), "PYFU_TEST_ORDER": os.pathsep.join(tests)}
    process = subprocess.Popen(command, cwd=work, env=env, start_new_session=True)
    try:
        process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        print(f"budget of {timeout:.0f} s spent: stopping mutmut", file=sys.stderr)
        os.killpg(process.pid, signal.SIGINT)
        try:
            process.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    return None


def read_statuses(work: Path, target: Target) -> dict[str, str]:
    done = subprocess.run([sys.executable, "-m", "mutmut", "results", "--all", "true"], cwd=work,
                          capture_output=True, text=True)
    statuses = {}
    selected = target.mutant_patterns()
    from fnmatch import fnmatch

    for line in done.stdout.splitlines():
        match = STATUS_LINE.match(line)
        if match and any(fnmatch(match.group(1), p) for p in selected):
            statuses[match.group(1)] = match.group(2).strip()
    return statuses


def mutant_diff(work: Path, mutant: str) -> str:
    """The changed lines of one mutant (``mutmut show``), for the report."""
    shown = subprocess.run([sys.executable, "-m", "mutmut", "show", mutant], cwd=work, capture_output=True, text=True)
    return "\n".join(line for line in shown.stdout.splitlines()
                     if line[:1] in "+-" and not line.startswith(("+++", "---")))


def run_target(name: str, target: Target, scratch: Path, budget_s: float, jobs: int, debug: bool,
               revision: str | None) -> Score:
    work = scratch / name
    copy_tree(work, revision)
    write_config(work, target, debug)
    start = time.monotonic()
    mutmut(work, "run", "--max-children", str(jobs), *target.mutant_patterns(), timeout=budget_s, tests=target.tests)
    equivalent = load_equivalent()
    statuses = read_statuses(work, target)
    return Score(name, statuses, {m: r for m, r in equivalent.items() if m in statuses}, time.monotonic() - start,
                 work)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("targets", nargs="*", help=f"targets to mutate (default: all): {', '.join(TARGETS)}")
    parser.add_argument("--list", action="store_true", help="print the targets and their tests, then exit")
    parser.add_argument("--budget-s", type=float, default=900, help="wall-clock budget per target (default 900)")
    parser.add_argument("--jobs", type=int, default=1, help="mutants tested in parallel (default 1: a shared machine)")
    parser.add_argument("--scratch", type=Path, default=Path("/tmp/pyfu-mutation"), help="where the copies go")
    parser.add_argument("--json", type=Path, help="also write the statuses per target to this file")
    parser.add_argument("--at", metavar="REV", help="mutate this commit's files instead of the working tree "
                        "(e.g. a 'before' score)")
    parser.add_argument("--show", action="store_true", help="print each survivor's changed lines")
    parser.add_argument("--debug", action="store_true", help="mutmut debug output (test names per mutant)")
    args = parser.parse_args(argv)
    if args.list:
        for name, target in TARGETS.items():
            functions = f" [{', '.join(target.functions)}]" if target.functions else ""
            print(f"{name:12s} {target.source}{functions}\n{'':12s} tests: {' '.join(expand_tests(target.tests))}")
        return 0
    unknown = [t for t in args.targets if t not in TARGETS]
    if unknown:
        parser.error(f"unknown target(s) {unknown}; choose from {list(TARGETS)}")
    scores = []
    for name in args.targets or list(TARGETS):
        scores.append(run_target(name, TARGETS[name], args.scratch, args.budget_s, args.jobs, args.debug, args.at))
        print(scores[-1].line(), flush=True)
    print("\nmutation score (killed / tested, equivalent mutants left out)")
    for score in scores:
        print(score.line())
        for mutant in score.survivors:
            print(f"    survived: {mutant} ({score.statuses[mutant]})")
            if args.show and score.work:
                print("        " + mutant_diff(score.work, mutant).replace("\n", "\n        "))
        for mutant, reason in score.equivalent.items():
            print(f"    equivalent: {mutant}: {reason}")
    if args.json:
        args.json.write_text(json.dumps({s.name: {"statuses": s.statuses, "equivalent": s.equivalent,
                                                  "percent": s.percent, "seconds": s.seconds} for s in scores},
                                        indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
