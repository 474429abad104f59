"""Bad input through the real ``pyfu`` console script: exit 2, the culprit in the first line of
stderr, no traceback — for every command group.

Starting Python and torch costs seconds on a small machine, so one subprocess runs the whole
table: it executes the installed ``pyfu`` script once per row (``runpy``, a fresh ``sys.argv``,
``SystemExit`` read as the exit status) and prints an uncaught exception's traceback exactly as
the interpreter would at the top of a real run."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from test_eval_labels_cli import corrupt, make_tree
from train_fixtures import tiny_recipe_data, write_recipe

REPO = Path(__file__).resolve().parent.parent
DEMO = str(REPO / "recipes" / "demo_cpu.yaml")
PYFU = Path(sys.executable).with_name("pyfu")

DRIVER = r"""
import contextlib, io, json, runpy, sys, traceback
script, rows = sys.argv[1], json.loads(sys.stdin.read())
results = []
for argv in rows:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        sys.argv = [script, *argv]
        try:
            runpy.run_path(script, run_name="__main__")
            code = 0
        except SystemExit as done:
            code = done.code if isinstance(done.code, int) else (0 if done.code is None else 1)
        except BaseException:
            traceback.print_exc()
            code = 1
    results.append({"code": code, "out": out.getvalue(), "err": err.getvalue()})
print(json.dumps(results))
"""


@dataclass(frozen=True)
class Case:
    """One bad input: the argv (``{name}`` fields filled from the prepared files), what the first
    line of stderr must name, and what else stderr must say."""

    id: str
    argv: tuple[str, ...]
    first: str
    also: str = ""
    fixed_by: int | None = None  # the issue that makes this row pass, while it does not yet


CASES = [
    # recipe
    Case("recipe-file-missing", ("recipe", "validate", "{tmp}/none.yaml"), "{tmp}/none.yaml"),
    Case("recipe-unknown-plugin", ("recipe", "validate", DEMO, "--set", "model.head.name=nope"), DEMO,
         "model.head.name"),
    Case("recipe-bad-yaml", ("recipe", "show", "{bad_yaml}"), "{bad_yaml}"),
    Case("recipe-import-path", ("recipe", "validate", DEMO, "--set", "model.head.name=os.system"), DEMO,
         "model.head.name"),
    Case("recipe-not-a-mapping", ("recipe", "validate", "{list_yaml}"), "{list_yaml}"),
    Case("recipe-unknown-key", ("graph", DEMO, "--set", "model.fusion.chanels=3"), DEMO, "model.fusion.chanels"),
    Case("recipe-base-missing", ("recipe", "validate", "{orphan_yaml}"), "{orphan_yaml}", "nowhere.yaml"),
    Case("recipe-binary-file", ("recipe", "validate", "{binary_yaml}"), "{binary_yaml}"),
    Case("recipe-zero-stride", ("recipe", "validate", DEMO, "--set", "model.fusion.levels[0].grid_stride=[0,4]"),
         DEMO, "model.fusion.levels[0].grid_stride"),
    # data
    Case("data-overlap-no-dataset", ("data", "overlap", "--dataset", "{tmp}/nowhere"), "{tmp}/nowhere"),
    Case("data-render-no-frame", ("data", "render", "--dataset", "{kitti}", "--sequence", "08", "--frame", "42",
                                  "--out", "{tmp}/r.png"), "000042.bin"),
    Case("data-truncated-scan", ("data", "overlap", "--dataset", "{broken_kitti}", "--sequences", "08"),
         "{broken_bin}"),
    Case("data-folder-for-a-scan", ("data", "overlap", "--dataset", "{folder_kitti}", "--sequences", "08"),
         "{folder_bin}"),
    # train
    Case("train-unknown-stage", ("train", "{recipe}", "--stages", "lidar,bogus"), "bogus"),
    Case("train-no-data", ("train", DEMO, "--set", "data.root={tmp}/nowhere"), "{tmp}/nowhere"),
    Case("train-out-dir-is-a-file", ("train", "{recipe}", "--stages", "lidar", "--out", "{a_file}"), "{a_file}"),
    # eval / predict
    Case("eval-no-checkpoint", ("eval", "{recipe}", "--checkpoint", "{tmp}/none.pt"), "{tmp}/none.pt"),
    Case("eval-junk-checkpoint", ("eval", "{recipe}", "--checkpoint", "{junk}"), "{junk}"),
    Case("eval-shape-mismatch", ("eval", "{recipe}", "--checkpoint", "{misfit}"), "{misfit}",
         "fusion_network.classifier.weight"),
    Case("eval-text-among-weights", ("eval", "{recipe}", "--checkpoint", "{text_weight}"), "{text_weight}",
         "fusion_network.classifier.bias"),
    Case("predict-junk-checkpoint", ("predict", "{recipe}", "--checkpoint", "{junk}", "--out", "{tmp}/p"), "{junk}"),
    Case("predict-out-is-a-file", ("predict", "{recipe}", "--checkpoint", "{fusion}", "--out", "{a_file}"),
         "{a_file}"),
    # eval-labels
    Case("eval-labels-no-predictions", ("eval-labels", "--dataset", "{labels_root}", "--predictions", "{tmp}/nowhere"),
         "{tmp}/nowhere"),
    Case("eval-labels-count-mismatch", ("eval-labels", "--dataset", "{labels_root}", "--predictions",
                                        "{labels_preds}"), "{bad_prediction}"),
    # plugins / check-plugin
    Case("plugins-show-unknown", ("plugins", "show", "nope_plugin"), "nope_plugin"),
    Case("plugins-show-wrong-kind", ("plugins", "show", "irb", "--kind", "head"), "irb"),
    Case("check-plugin-unknown", ("check-plugin", "nope_plugin"), "nope_plugin"),
    Case("check-plugin-bad-params", ("check-plugin", "irb", "--params", '{{"expansion": "many"}}'), "irb"),
]


def _prepare(tmp: Path, trained_run) -> dict[str, str]:
    """The files the rows name, all under ``tmp`` (the shared training outputs are only read)."""
    import torch

    from pyfu_registry.train.checkpoint import load_checkpoint, save_checkpoint

    recipe, out, _ = trained_run
    values = {"tmp": str(tmp)}
    (tmp / "bad.yaml").write_text("model: [unclosed\n")
    (tmp / "list.yaml").write_text("- just\n- a list\n")
    (tmp / "orphan.yaml").write_text("extends: nowhere.yaml\n")
    (tmp / "junk.pt").write_bytes(b"not a checkpoint")
    (tmp / "binary.yaml").write_bytes(b"\xff\xfe\x00model: \x81\x82\n")
    (tmp / "a_file").write_text("a file where a folder belongs\n")
    values.update(bad_yaml=str(tmp / "bad.yaml"), list_yaml=str(tmp / "list.yaml"),
                  orphan_yaml=str(tmp / "orphan.yaml"), binary_yaml=str(tmp / "binary.yaml"), junk=str(tmp / "junk.pt"), a_file=str(tmp / "a_file"))
    values["recipe"] = str(write_recipe(tmp / "tiny.yaml", tiny_recipe_data(recipe.data.root, tmp / "run")))
    values["fusion"] = str(out / "fusion" / "checkpoint.pt")
    payload = load_checkpoint(out / "fusion")
    payload["model"]["fusion_network.classifier.weight"] = torch.zeros(20, 9, 1, 1)
    values["misfit"] = str(save_checkpoint(tmp / "misfit.pt", payload))
    payload["model"]["fusion_network.classifier.bias"] = "not a tensor"
    payload["model"].pop("fusion_network.classifier.weight")
    values["text_weight"] = str(save_checkpoint(tmp / "text_weight.pt", payload))
    values["kitti"] = str(recipe.data.root)
    for name in ("broken_kitti", "folder_kitti"):
        shutil.copytree(Path(recipe.data.root) / "sequences" / "08", tmp / name / "sequences" / "08")
    scan = tmp / "broken_kitti" / "sequences" / "08" / "velodyne" / "000002.bin"
    scan.write_bytes(scan.read_bytes()[:-6])  # not a whole number of float32 x 4 records
    folder = tmp / "folder_kitti" / "sequences" / "08" / "velodyne" / "000003.bin"
    folder.unlink()
    folder.mkdir()
    values.update(broken_kitti=str(tmp / "broken_kitti"), broken_bin=str(scan), folder_kitti=str(tmp / "folder_kitti"),
                  folder_bin=str(folder))
    labels_root, labels_preds = make_tree(tmp / "labels")
    values.update(labels_root=str(labels_root), labels_preds=str(labels_preds),
                  bad_prediction=str(corrupt("count", labels_root, labels_preds)))
    return values


@pytest.fixture(scope="module")
def outcomes(trained_run, tmp_path_factory) -> dict[str, tuple[Case, dict]]:
    """Every row run through the console script in one subprocess."""
    tmp = tmp_path_factory.mktemp("cli_errors")
    values = _prepare(tmp, trained_run)
    rows = [[a.format(**values) for a in case.argv] for case in CASES]
    done = subprocess.run([sys.executable, "-c", DRIVER, str(PYFU)], input=json.dumps(rows), capture_output=True,
                          text=True, timeout=600, cwd=tmp)
    assert done.returncode == 0, done.stderr[-3000:]
    results = json.loads(done.stdout.splitlines()[-1])
    return {case.id: (case.__class__(case.id, case.argv, case.first.format(**values), case.also.format(**values),
                                     case.fixed_by), result) for case, result in zip(CASES, results)}


def _param(case: Case):
    marks = [pytest.mark.xfail(strict=False, reason=f"fixed by issue {case.fixed_by}")] if case.fixed_by else []
    return pytest.param(case.id, id=case.id, marks=marks)


@pytest.mark.parametrize("case_id", [_param(c) for c in CASES])
def test_bad_input_exits_2_naming_the_culprit_without_traceback(outcomes, case_id):
    case, result = outcomes[case_id]
    err = result["err"]
    assert "Traceback" not in err, err
    assert result["code"] == 2, (result["code"], err)
    first_line = err.strip().splitlines()[0] if err.strip() else ""
    assert first_line.startswith("pyfu: error:"), err
    assert case.first in first_line, (case.first, err)
    assert case.also in err, (case.also, err)
