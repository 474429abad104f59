"""Logger plugins after a tiny real training: TensorBoard's event files read back with its own
EventAccumulator, the MLflow run with MlflowClient (params, metric history, artefacts); a logger
that raises is named in one line and training finishes; a bad logger reference is bad input."""

from __future__ import annotations

import math
from collections.abc import Mapping

import pytest

from pyfu_registry.interfaces import LogArtefacts, Logger, LoggerSession, LogRun, PluginParams
from pyfu_registry.registry import Source, get_registry, reset_registry
from pyfu_registry.train.metrics_log import read_metrics
from train_fixtures import tiny_recipe

STAGES = [{"name": "lidar", "iterations": 3, "batch_size": 2, "val_every": 2, "val_batches": 1,
           "optimizer": {"name": "adam", "lr": 0.002}}]


def _train(tiny_root, out, loggers):
    from pyfu_registry.train.engine import train

    recipe = tiny_recipe(tiny_root, out, STAGES, loggers=loggers)
    results = train(recipe)
    assert len(results) == 1 and results[0].complete
    return recipe, results[0]


def test_tensorboard_and_mlflow_get_params_metrics_and_artefacts(tiny_root, tmp_path):
    pytest.importorskip("tensorboard", reason='needs the tensorboard extra: pip install -e ".[tensorboard]"')
    pytest.importorskip("mlflow", reason='needs the mlflow extra: pip install -e ".[mlflow]"')
    from mlflow.tracking import MlflowClient
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = tmp_path / "run"
    recipe, result = _train(tiny_root, out, [{"name": "tensorboard"}, {"name": "mlflow"}])
    log = result.directory / "metrics.jsonl"
    losses = {r["iteration"]: r["loss"] for r in read_metrics(log, "train")}
    mious = {r["iteration"]: r["miou"] for r in read_metrics(log, "valid")}
    assert sorted(losses) == [1, 2, 3] and sorted(mious) == [2, 3]

    events = EventAccumulator(str(result.directory / "tensorboard"), size_guidance={"images": 0, "scalars": 0})
    events.Reload()
    tags = events.Tags()
    assert {"train/loss", "train/lr", "train/samples_per_s", "valid/miou"} <= set(tags["scalars"])
    assert [(e.step, pytest.approx(e.value, rel=1e-6)) for e in events.Scalars("train/loss")] == \
        [(i, losses[i]) for i in (1, 2, 3)]
    assert [(e.step, pytest.approx(e.value, rel=1e-6)) for e in events.Scalars("valid/miou")] == \
        [(i, mious[i]) for i in (2, 3)]
    assert "curves" in tags["images"] and events.Images("curves")[0].width > 100
    assert {"recipe/text_summary", "checkpoint/text_summary"} <= set(tags["tensors"])

    client = MlflowClient(tracking_uri=(out / "mlruns").resolve().as_uri())
    experiment = client.get_experiment_by_name(recipe.name)
    (run,) = client.search_runs([experiment.experiment_id])
    assert run.info.status == "FINISHED" and run.info.run_name == f"{recipe.name}/lidar"
    params = run.data.params
    assert params["train.seed"] == "0" and params["train.stages.0.iterations"] == "3"
    assert params["model.lidar_backbone.name"] == "small_rv" and params["data.dataset"] == "synthetic"
    assert run.data.tags["pyfu.checkpoint"] == str(result.checkpoint)
    assert run.data.tags["pyfu.fingerprint"] == result.fingerprint.digest
    history = client.get_metric_history(run.info.run_id, "train/loss")
    assert [(m.step, m.value) for m in sorted(history, key=lambda m: m.step)] == [(i, losses[i]) for i in (1, 2, 3)]
    assert [(m.step, m.value) for m in client.get_metric_history(run.info.run_id, "valid/miou")] == \
        [(i, mious[i]) for i in (2, 3)]
    artefacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert artefacts == {"curves.png", "metrics.jsonl", "recipe.yaml"}
    recipe_text = client.download_artifacts(run.info.run_id, "recipe.yaml", str(tmp_path))
    assert "small_rv" in open(recipe_text, encoding="utf-8").read()


class _Params(PluginParams):
    fail_in: str = "log_metrics"


class _Session(LoggerSession):
    def __init__(self, params: _Params, calls: list) -> None:
        self.params, self.calls = params, calls

    def _maybe_fail(self, what: str) -> None:
        self.calls.append(what)
        if what == self.params.fail_in:
            raise RuntimeError(f"back end refused\nin {what}")

    def log_metrics(self, step: int, metrics: Mapping[str, float]) -> None:
        self._maybe_fail("log_metrics")

    def log_artefacts(self, artefacts: LogArtefacts) -> None:
        self._maybe_fail("log_artefacts")

    def close(self) -> None:
        self._maybe_fail("close")


CALLS: list[str] = []


class ExplodingLogger(Logger[_Params]):
    name = "exploding"
    summary = "raises where its params say"

    def start(self, params: _Params, run: LogRun) -> _Session:
        if params.fail_in == "start":
            raise ValueError("cannot reach the server")
        CALLS.append("start")
        return _Session(params, CALLS)


class RecordingLogger(Logger[PluginParams]):
    name = "recording"
    summary = "keeps every call"

    def start(self, params: PluginParams, run: LogRun) -> _Session:
        CALLS.append(f"recording start {run.stage} {run.start_iteration}/{run.max_iterations}")
        return _Session(_Params(fail_in="never"), CALLS)


@pytest.fixture
def test_loggers():
    registry = get_registry()
    for cls in (ExplodingLogger, RecordingLogger):
        registry.register_class(cls, Source(f"{cls.name} = tests:{cls.__name__}", "test-dist", "1.0"))
    CALLS.clear()
    yield
    reset_registry()


@pytest.mark.parametrize("fail_in", ["start", "log_metrics", "log_artefacts"])
def test_a_failing_logger_is_named_once_and_training_finishes(tiny_root, tmp_path, capsys, test_loggers, fail_in):
    _, result = _train(tiny_root, tmp_path / "run", [{"name": "exploding", "params": {"fail_in": fail_in}},
                                                     {"name": "recording"}])
    assert result.checkpoint.is_file()
    lines = [line for line in capsys.readouterr().err.splitlines() if "logger 'exploding'" in line]
    assert len(lines) == 1, lines
    assert f"failed in {fail_in}" in lines[0] and "continues without it" in lines[0]
    # the other logger saw the whole stage: start, a log_metrics per step, artefacts, close
    assert "recording start lidar 0/3" in CALLS
    assert CALLS.count("log_metrics") >= 3 and CALLS[-1] == "close"


def test_a_bad_logger_reference_is_bad_input_naming_its_recipe_path(tiny_root, tmp_path):
    from pyfu_registry.errors import PyfuError
    from pyfu_registry.graph import validate_recipe

    for loggers, words in (([{"name": "tensorbord"}], ["train.loggers[0].name", "tensorboard"]),
                           ([{"name": "mlflow", "params": {"uri": "x"}}], ["train.loggers[0].params", "uri"])):
        recipe = tiny_recipe(tiny_root, tmp_path / "bad", STAGES, loggers=loggers)
        with pytest.raises(PyfuError) as caught:
            validate_recipe(recipe)
        assert all(w in str(caught.value) for w in words), str(caught.value)


def test_logger_params_are_flat_scalars():
    from pyfu_registry.train.loggers import flat_params

    flat = flat_params({"a": {"b": [1, 2], "c": [{"d": 1.5}, {"e": None}]}, "f": "x"})
    assert flat == {"a.b": "[1, 2]", "a.c.0.d": 1.5, "a.c.1.e": None, "f": "x"}
    assert not any(isinstance(v, float) and math.isnan(v) for v in flat.values())
