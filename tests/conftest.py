"""Shared fixtures: the repository's recipes folder, a recipe writer for bad-recipe cases, and the
tiny training data and run (session-scoped: built once per test run, whichever modules use them)."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parent.parent
RECIPES = REPO / "recipes"


def pytest_configure(config: pytest.Config) -> None:
    """The on-disk spec cache (``pyfu_registry.spec_cache``) in a folder of this test run, not the user's."""
    import os
    import tempfile

    if "PYFU_CACHE_DIR" not in os.environ:
        os.environ["PYFU_CACHE_DIR"] = config._pyfu_cache_dir = tempfile.mkdtemp(prefix="pyfu-test-cache-")


def pytest_unconfigure(config: pytest.Config) -> None:
    """The spec cache this run made goes with it."""
    import shutil

    if getattr(config, "_pyfu_cache_dir", None):
        shutil.rmtree(config._pyfu_cache_dir, ignore_errors=True)


#: The test files that take longest (measured: ``bash scripts/test.sh --durations=0``), longest first.
#: They are collected first, and scripts/test.sh keeps pytest-xdist to that order (one file per
#: worker, ``--no-loadscope-reorder``), so the long files start first and the short ones fill the
#: other workers meanwhile, instead of a long file starting last.
LONGEST_FILES = ("test_study_ray.py", "test_train_ddp.py", "test_export_onnx.py", "test_train_demo.py",
                 "test_train_ddp_faults.py", "test_plugin_scaffold.py", "test_train_store.py", "test_locks.py",
                 "test_train_interrupt.py", "test_promises.py", "test_timm_backbones.py", "test_study_run.py",
                 "test_cli_errors.py", "test_threads.py")


#: Tests the quick tier (``-m "not slow"``) leaves out besides those marked ``slow`` in their files:
#: more cases of a kind of test the quick tier runs once already (the full suite runs them all).
QUICK_LEAVES_OUT = (
    "tests/test_study_run.py::test_two_studies_share_a_store",
    "tests/test_study_run.py::test_interrupted_study_continues_without_retraining",
    # the tiny study of three variants x two seeds (a session fixture, 13 s): the quick tier's real
    # study is test_progress_line_and_a_changed_variant_reruns; the runner's logic is by hand
    # (test_unit_study_runner)
    "tests/test_study_run.py::test_outputs_have_the_issue_format",
    "tests/test_study_run.py::test_miou_is_the_evaluation_of_the_last_stage",
    "tests/test_study_run.py::test_rows_of_a_seed_share_the_lidar_and_camera_stages",
    "tests/test_train_loggers.py::test_a_failing_logger_is_named_once_and_training_finishes[log_",
    "tests/test_extras.py::test_export_without_the_extra_exits_2_with_the_install_line[onnxruntime]",
    "tests/test_progress.py::test_data_overlap_on_a_terminal_counts_the_scans",
    "tests/test_plugin_scaffold.py::test_an_existing_non_empty_out_is_refused",
    "tests/test_plugin_scaffold.py::test_the_skeleton_installs_and_passes_check_plugin[lidar_backbone]",
    "tests/test_plugin_scaffold.py::test_the_skeleton_installs_and_passes_check_plugin[camera_backbone]",
    "tests/test_plugin_scaffold.py::test_the_skeleton_installs_and_passes_check_plugin[head]",
    "tests/test_plugin_scaffold.py::test_the_skeleton_installs_and_passes_check_plugin[logger]",
    "tests/test_thirdparty_plugin.py::test_pyfu_plugins_doctor_reports_every_problem",
    "tests/test_promises.py::test_check_plugin_cli_names_the_broken_promise",
    "tests/test_data_pandaset_synth.py::test_paper_pandaset_table_in_order",
    # the conformance kit over every built-in plugin: one per kind stays quick
    *(f"tests/test_conformance.py::test_every_installed_plugin_conforms[pyfu-registry:{name}]"
      for name in ("efficientps_rv", "timm_rv", "efficientps", "pspnet", "timm_camera", "irb", "lidar_semantic",
                   "mlflow")),
    # one case each of a kind the quick tier runs elsewhere (the e2e trainings, subprocesses of the CLI)
    "tests/test_threads.py::test_pyfu_sets_passive_before_torch_loads_and_keeps_the_users_choice[users]",
    "tests/test_cli_errors.py::",  # exit 2 without a traceback: test_train_cli, test_smaller_faults
    "tests/test_conformance.py::test_a_correct_plugin_passes_every_check",  # the kit per kind stays
    "tests/test_guard_runtime.py::test_the_installed_pyfu_command_stops_a_lying_plugin",  # in-process guard
    "tests/test_train_faults.py::test_bad_checkpoint_weights_are_refused_naming_the_key[<lambda>-non-finite",
    "tests/test_thirdparty_plugin.py::test_check_plugin_cli_on_the_installed_package",  # test_conformance's
    "tests/test_cli_startup.py::test_a_command_that_needs_the_registry_still_loads_it",
    "tests/test_timm_backbones.py::test_demo_timm_recipe_trains_a_few_iterations",  # timm conformance stays
    "tests/test_extras.py::test_export_without_the_extra_exits_2_with_the_install_line[onnx]",  # unit: export
    "tests/test_guarded_writes.py::test_predict_with_pictures_on_a_full_disk_exits_2_naming_the_file",
    "tests/test_weak_spots_training.py::test_resume_in_the_middle_of_an_epoch_matches_an_uninterrupted_run",
    "tests/test_paper_backbones.py::test_efficientps_full_size_spec_and_params",  # pspnet's stays
    "tests/test_checkpoint_integrity.py::test_eval_predict_export_refuse_another_geometry_listing_it_unless",
    "tests/test_recipe_holes.py::test_bad_files_are_refused_naming_the_file_also_through_extends[content2",
    "tests/test_train_stages.py::test_strict_hand_over_names_missing_keys",  # test_unit_handover's refusals
    "tests/test_promises.py::test_the_kit_fails_the_check_of_the_broken_promise[batch_one_block]",
    "tests/test_paper_pfb_head.py::test_fusion_stage_starts_head_from_lidar_head[False]",
    "tests/test_paper_pfb_head.py::test_paper_pfb_heads_fit_the_lidar_head_only_at_its_widths[semantic_kitti_pfb_irb1]",
    "tests/test_paper_pfb_head.py::test_paper_pfb_heads_fit_the_lidar_head_only_at_its_widths[pandaset_pfb",
    "tests/test_data_digest.py::test_a_data_set_regenerated_in_place_is_retrained_not_reused",
    "tests/test_unit_export_flow.py::test_a_checkpoint_without_the_fusion_network_",  # trains; export's own stays
    # more of a kind the quick tier runs once (measured idle this stop: 2 min 34 s with them)
    "tests/test_train_resume.py::test_resume_after_interruption_matches_uninterrupted_run",  # sigterm interrupt
    "tests/test_smaller_faults.py::test_the_study_stop_message_names_the_real_way_to_continue",  # the same
    "tests/test_messages_and_plan.py::test_check_plugin_prints_the_input_it_fed_a_fusion_block",  # the kit per kind
    "tests/test_train_handover.py::test_fusion_trains_camera_from_scratch_or_from_local_weights",  # unit_handover
    "tests/test_data_pandaset_synth.py::test_demo_pandaset_trains_and_evaluates",  # the demo trains end to end
    "tests/test_progress.py::test_graph_on_a_terminal_shows_its_phases_and_keeps_stdout_json",
    "tests/test_timm_backbones.py::test_timm_models_pass_the_conformance_suite[timm_camera-resnet18]",  # timm_rv's
    "tests/test_train_store.py::test_resume_refuses_a_changed_learning_rate_naming_it",  # unit_fingerprint
    "tests/test_locks.py::test_sigkilled_pyfu_train_leaves_a_lock_the_next_run_takes_over",
    "tests/test_conformance.py::test_pytest_conformance_on_the_installed_distribution",  # unit_pytest_plugin
    "tests/test_paper_pfb_head.py::test_fusion_stage_starts_head_from_lidar_head[True]",  # unit_handover
    *(f"tests/test_timm_backbones.py::test_timm_models_pass_the_conformance_suite[{case}]"
      for case in ("timm_camera-mobilenetv3_small_050", "timm_camera-convnext_atto", "timm_rv-resnet18",
                   "timm_rv-mobilenetv3_small_050")),
)


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """An exhaustive test is a slow one too, so the quick tier ``-m "not slow"`` (whose ``-m``
    replaces the default ``not exhaustive``) leaves it out as well, and so is each test of
    :data:`QUICK_LEAVES_OUT`; the longest files go first."""
    for item in items:
        if item.get_closest_marker("slow"):
            continue
        if item.get_closest_marker("exhaustive") or item.nodeid.startswith(QUICK_LEAVES_OUT):
            item.add_marker(pytest.mark.slow)
    rank = {name: i for i, name in enumerate(LONGEST_FILES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: each file keeps its order
    _mutation_order(items)


def _mutation_order(items: list[pytest.Item]) -> None:
    """``PYFU_TEST_ORDER`` (set by scripts/mutation.py: a target's test patterns, ``:``-separated):
    the tests run in that order, by-hand tests before training ones, so that under ``-x`` a killed
    mutant costs seconds (mutmut hands its tests over sorted by name)."""
    import os
    from fnmatch import fnmatch

    order = os.environ.get("PYFU_TEST_ORDER")
    if not order:
        return
    patterns = order.split(os.pathsep)

    def place(item: pytest.Item) -> int:
        file = item.nodeid.split("::")[0]
        return next((i for i, p in enumerate(patterns) if fnmatch(item.nodeid, p) or fnmatch(file, p)), len(patterns))

    items.sort(key=place)


@pytest.fixture
def read_only_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """Make ``tmp_path/NAME`` a read-only folder; as root (who writes anywhere) the guarded write's
    temporary file fails as on a read-only file system. Made writable again afterwards."""
    import errno
    import os

    made: list[Path] = []

    def make(name: str = "read_only") -> Path:
        folder = tmp_path / name
        folder.mkdir()
        folder.chmod(0o555)
        made.append(folder)
        if os.geteuid() == 0:
            import pyfu_registry.outputs as outputs

            def refused(*args, **kwargs):
                raise OSError(errno.EROFS, os.strerror(errno.EROFS))

            monkeypatch.setattr(outputs.tempfile, "mkstemp", refused)
        return folder

    yield make
    for folder in made:
        folder.chmod(0o755)


@pytest.fixture
def write_recipe(tmp_path: Path):
    """Write a recipe mapping (extending the CPU demo unless told otherwise) and return its path."""

    def write(data: dict, name: str = "recipe.yaml", extends: str | None = str(RECIPES / "demo_cpu.yaml")) -> Path:
        body = dict(data)
        if extends:
            body = {"extends": extends, **body}
        path = tmp_path / name
        path.write_text(yaml.safe_dump(body, sort_keys=False))
        return path

    return write


@pytest.fixture(scope="session")
def tiny_root(tmp_path_factory) -> Path:
    """A tiny synthetic SemanticKITTI-layout data set (sequences 00 and 08, 6 scans each)."""
    from train_fixtures import make_tiny_root  # imported here: collection stays free of torch

    return make_tiny_root(tmp_path_factory.mktemp("train_data"))


@pytest.fixture(scope="session")
def trained_run(tiny_root, tmp_path_factory):
    """The three stages of the tiny recipe trained once (fp32): ``(recipe, out_dir, results)``, shared by
    the tests that inspect their outputs. Treat the outputs as read-only."""
    from train_fixtures import train_tiny_run

    return train_tiny_run(tiny_root, tmp_path_factory.mktemp("train_run") / "run")
