"""``pyfu study --executor ray`` on a real local Ray cluster (``ray start --head --num-cpus 2`` on
127.0.0.1): the same study.json metrics as the local executor run for run, a Ray worker killed
mid-stage retried from the store with the same numbers and the retried run named; bad input
(no Ray, a relative store, Ray options without Ray) exits 2 before anything trains."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from pyfu_registry.study import load_study
from pyfu_registry.study.plan import longest_first, plan_study, stage_cost
from pyfu_registry.study.runner import recipe_sha256
from study_fixtures import write_tiny_study

PYFU = [sys.executable, "-m", "pyfu_registry.cli"]
VARIANTS = {"LF": {"recipe": "lf.yaml"}, "PyFu": {}}
#: Fusion long enough to be killed in the middle, with checkpoints to resume from.
FUSION = {"name": "fusion", "iterations": 24, "batch_size": 2, "checkpoint_every": 4,
          "optimizer": {"name": "sgd", "lr": 0.01}}


def _env() -> dict[str, str]:
    return dict(os.environ, OMP_NUM_THREADS="1", PYTHONUNBUFFERED="1", RAY_USAGE_STATS_ENABLED="0")


def _study(folder: Path, root: Path) -> Path:
    path = write_tiny_study(folder, root, seeds=(0, 1), variants=VARIANTS)
    base = yaml.safe_load((folder / "base.yaml").read_text())
    base["train"]["stages"][2] = FUSION
    (folder / "base.yaml").write_text(yaml.safe_dump(base, sort_keys=False))
    return path


def _metrics(out: Path) -> dict:
    record = json.loads((out / "study.json").read_text())
    assert record["complete"]
    return {(r["variant"], r["seed"]): (r["miou"], r["per_class"], r["source"],
                                         [(s["name"], s["fingerprint"], s["reused"]) for s in r["stages"]])
            for r in record["runs"]}


def test_the_plan_trains_each_shared_stage_once(tiny_root, tmp_path):
    study = load_study(_study(tmp_path / "files", tiny_root))
    runs = [(v.name, s, v.recipe(s, tmp_path / "runs" / v.name / str(s)), "") for s in study.seeds for v in study.variants]
    runs = [(v, s, r, recipe_sha256(r)) for v, s, r, _ in runs]
    stages, nodes = plan_study(runs, tmp_path / "store", "cpu")
    names = sorted(n.name for n in stages.values())
    assert names == ["camera", "camera", "fusion", "fusion", "fusion", "fusion", "lidar", "lidar"]
    for node in stages.values():
        if node.name != "fusion":  # shared by both rows of its seed
            assert len(node.runs) == 2 and node.runs[0].endswith(node.runs[1][-6:])
        else:
            assert len(node.runs) == 1 and len(node.upstream) == 1 and stages[node.upstream[0]].name == "camera"
    assert [len(n.stages) for n in nodes] == [3, 3, 3, 3]
    order = list(stages)
    assert all(order.index(u) < order.index(k) for k, n in stages.items() for u in n.upstream)  # topological
    # Ray is handed the stages upstream first and, of those at one depth, the most work first: PyFu's
    # fusion stages (PFB + PFH + late fusion) before LF's (late fusion only), both seeds
    submitted = longest_first(stages)
    assert all(submitted.index(u) < submitted.index(k) for k, n in stages.items() for u in n.upstream)
    fusions = [stages[k].runs[0] for k in submitted if stages[k].name == "fusion"]
    assert [label.split()[0] for label in fusions] == ["PyFu", "PyFu", "LF", "LF"], fusions
    assert stage_cost(stages[submitted[-4]]) > stage_cost(stages[submitted[-1]]) > 0


@pytest.fixture(scope="module")
def study_files(tiny_root, tmp_path_factory):
    return _study(tmp_path_factory.mktemp("ray_study") / "files", tiny_root)


@pytest.fixture(scope="module")
def local_metrics(study_files, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    done = subprocess.run([*PYFU, "study", str(study_files), "--out", str(out), "--set", "train.threads=1"],
                          env=_env(), capture_output=True, text=True, timeout=900)
    assert done.returncode == 0, done.stderr[-3000:]
    return _metrics(out)


@pytest.fixture(scope="module")
def cluster():
    pytest.importorskip("ray", reason='needs the ray extra: pip install -e ".[ray]"')
    from ray_fixtures import local_ray_cluster

    with local_ray_cluster(num_cpus=2) as address:
        yield address


@pytest.mark.slow
def test_ray_gives_the_local_numbers_run_for_run_with_a_worker_killed(study_files, local_metrics, cluster, tmp_path):
    """Through --address: the local executor's study.json metrics run for run, even with the Ray worker of one
    fusion stage killed mid-run (retried from its store checkpoint, the retried run named); a line as each task
    starts and ends, shared stages once, the study's own bar."""
    out = tmp_path / "out"
    command = [*PYFU, "study", str(study_files), "--out", str(out), "--set", "train.threads=1", "--executor", "ray",
               "--address", cluster, "--retries", "2"]
    study = subprocess.Popen(command, env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    lines, killed = [], None
    try:
        for line in study.stderr:
            lines.append(line)
            found = re.search(r"start stage fusion \w+ \((PyFu seed 0)\) on [^ ]+:(\d+) \(attempt 1\)", line)
            if found and killed is None:
                os.kill(int(found.group(2)), signal.SIGKILL)  # the Ray worker training that stage
                killed = found.group(1)
        study.wait(timeout=900)
    finally:
        if study.poll() is None:
            study.kill()
    log = "".join(lines)
    assert killed == "PyFu seed 0", log[-3000:]
    assert study.returncode == 0, log[-4000:]
    assert re.search(r"retrying stage fusion \w+ \(PyFu seed 0\) \(attempt 2 of 3\): its Ray worker died", log), \
        log[-3000:]
    assert re.search(r"start stage fusion \w+ \(PyFu seed 0\) on [^ ]+ \(attempt 2\)", log), log[-3000:]
    assert _metrics(out) == local_metrics
    assert "cluster at " + cluster in log
    for label in ("LF seed 0", "PyFu seed 0", "PyFu seed 1"):  # a line as each task starts and ends: worker, time
        assert re.search(rf"start stage fusion \w+ \({label}\) on [^ ]+:\d+ \(attempt 1\)", log), log[-3000:]
        assert re.search(rf"done stage fusion \w+ \({label}\) on [^ ]+:\d+ in [\d.]+ s", log), log[-3000:]
    assert len(re.findall(r"done stage lidar", log)) == 2  # once per seed, shared by both rows
    assert "4/4" in log  # the study's own bar


def _exit_2(*args: str, capsys) -> str:
    """``pyfu ARGS`` through the CLI's main in this process: exit 2 and no traceback; its stderr."""
    from pyfu_registry.cli.main import main

    capsys.readouterr()
    code = main(list(args))
    err = capsys.readouterr().err
    assert code == 2 and "Traceback" not in err, err
    return err


def test_without_ray_the_ray_executor_is_bad_input_with_the_install_line(study_files, tmp_path, capsys,
                                                                         monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails as if it were not installed
    err = _exit_2("study", str(study_files), "--out", str(tmp_path / "out"), "--executor", "ray", capsys=capsys)
    assert 'pip install -e ".[ray]"' in err and not (tmp_path / "out").exists()


def test_ray_options_need_the_ray_executor_and_an_absolute_store(study_files, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    err = _exit_2("study", str(study_files), "--out", str(tmp_path / "out"), "--address", "auto", capsys=capsys)
    assert "--address apply to --executor ray only" in err
    pytest.importorskip("ray", reason='needs the ray extra: pip install -e ".[ray]"')
    err = _exit_2("study", str(study_files), "--out", str(tmp_path / "out"), "--executor", "ray",
                  "--store", "relative/stages", capsys=capsys)
    assert "absolute" in err and "relative/stages" in err and not (tmp_path / "relative").exists()
    from ray_fixtures import free_port

    nobody = f"127.0.0.1:{free_port()}"  # nothing listens there: refused at once, not Ray's minutes of retries
    err = _exit_2("study", str(study_files), "--out", str(tmp_path / "out2"), "--executor", "ray", "--address", nobody,
                  capsys=capsys)
    assert f"cannot reach the Ray cluster at {nobody}" in err


@pytest.mark.slow
def test_a_run_that_keeps_failing_is_named_and_exits_1_the_others_finish(tiny_root, cluster, tmp_path):
    variants = {"LF": {"recipe": "lf.yaml"}, "diverges": {"set": {"train.stages[2].optimizer.lr": 1e30}}}
    path = write_tiny_study(tmp_path / "files", tiny_root, seeds=(0,), variants=variants)
    out = tmp_path / "out"
    done = subprocess.run([*PYFU, "study", str(path), "--out", str(out), "--set", "train.threads=1", "--executor",
                           "ray", "--address", cluster, "--retries", "1"], env=_env(), capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 1, done.stderr[-3000:]
    log = done.stderr
    assert re.search(r"retrying stage fusion \w+ \(diverges seed 0\) \(attempt 2 of 2\): PyfuError: .*loss is", log)
    assert re.search(r"pyfu: error: run\(s\) of the study failed.*\n- stage fusion \w+ \(diverges seed 0\): "
                     r"PyfuError: .*loss is", log), log[-3000:]
    assert "FAILED stage fusion" in log and "done evaluation of diverges" not in log
    record = json.loads((out / "study.json").read_text())
    assert [(r["variant"], r["seed"]) for r in record["runs"]] == [("LF", 0)]  # what finished stays finished
