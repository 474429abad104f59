"""Logger ``mlflow``: one MLflow run per stage run, a local ``file:`` store by default (extra ``mlflow``)."""

from __future__ import annotations

import os
import time
from collections.abc import Mapping
from pathlib import Path

from pydantic import Field

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import LogArtefacts, Logger, LoggerSession, LogRun, PluginParams

from . import require

#: MLflow 3 refuses a ``file:`` store unless this is set ("maintenance mode"); the default store is one.
ALLOW_FILE_STORE = "MLFLOW_ALLOW_FILE_STORE"
#: MLflow takes at most this many parameters per request.
PARAMS_PER_BATCH = 100


class MlflowParams(PluginParams):
    tracking_uri: str | None = Field(None, description="MLflow tracking URI (default: file: store <run folder>/mlruns)")
    experiment: str | None = Field(None, description="experiment name (default: the recipe's name)")
    log_checkpoint: bool = Field(False, description="also copy the final checkpoint file into the run's artefacts")


def default_tracking_uri(run: LogRun) -> str:
    """The local file store beside the run's outputs."""
    return (Path(run.run_dir) / "mlruns").resolve().as_uri()


class MlflowSession(LoggerSession):
    """An MLflow run through ``MlflowClient`` (no global active run: stages never mix)."""

    def __init__(self, client, run_id: str, log_checkpoint: bool) -> None:  # noqa: ANN001 - MlflowClient
        self.client, self.run_id, self.log_checkpoint = client, run_id, log_checkpoint
        self.finished = False

    def log_metrics(self, step: int, metrics: Mapping[str, float]) -> None:
        from mlflow.entities import Metric

        now = int(time.time() * 1000)
        self.client.log_batch(self.run_id, metrics=[Metric(k, float(v), now, step) for k, v in metrics.items()])

    def log_artefacts(self, artefacts: LogArtefacts) -> None:
        self.client.set_tag(self.run_id, "pyfu.checkpoint", str(artefacts.checkpoint))
        for path in artefacts.files:
            self.client.log_artifact(self.run_id, str(path))
        if self.log_checkpoint and artefacts.checkpoint.is_file():
            self.client.log_artifact(self.run_id, str(artefacts.checkpoint))
        self.finished = True

    def close(self) -> None:
        self.client.set_terminated(self.run_id, status="FINISHED" if self.finished else "KILLED")


class MlflowLogger(Logger[MlflowParams]):
    name = "mlflow"
    summary = "MLflow tracking (params, metric history, curves, checkpoint path); needs the mlflow extra"

    def start(self, params: MlflowParams, run: LogRun) -> MlflowSession:
        require("mlflow", "mlflow")
        from mlflow.entities import Param
        from mlflow.tracking import MlflowClient

        uri = params.tracking_uri or default_tracking_uri(run)
        if uri.startswith("file:") or "://" not in uri:
            os.environ.setdefault(ALLOW_FILE_STORE, "true")  # a local folder store, as asked for
        client = MlflowClient(tracking_uri=uri)
        name = params.experiment or run.recipe_name
        experiment = client.get_experiment_by_name(name)
        experiment_id = experiment.experiment_id if experiment is not None else client.create_experiment(name)
        tags = {"pyfu.stage": run.stage, "pyfu.fingerprint": run.fingerprint, "pyfu.world_size": str(run.world_size),
                "pyfu.start_iteration": str(run.start_iteration)}
        created = client.create_run(experiment_id, run_name=f"{run.recipe_name}/{run.stage}", tags=tags)
        run_id = created.info.run_id
        values = [Param(k, str(v)) for k, v in sorted(run.params.items())]
        for i in range(0, len(values), PARAMS_PER_BATCH):
            client.log_batch(run_id, params=values[i:i + PARAMS_PER_BATCH])
        client.log_text(run_id, run.recipe_yaml, "recipe.yaml")
        return MlflowSession(client, run_id, params.log_checkpoint)


@hookimpl
def pyfu_plugins() -> list[type]:
    return [MlflowLogger]
