"""The conformance checks of the ``logger`` kind: a whole session on a made-up stage run, in a
temporary folder, and a session closed early (a stage stopped before its end)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from ..interfaces import LogArtefacts, LoggerSession, LogRun
from .checks import PromiseBroken, Subject, _check

LOGGER = ("logger",)


def example_run(folder: Path) -> LogRun:
    """A stage run as the engine describes it, its folders inside ``folder``."""
    stage_dir = folder / "stages" / "lidar"
    stage_dir.mkdir(parents=True)
    return LogRun(recipe_name="conformance", stage="lidar", run_dir=folder, stage_dir=stage_dir,
                  fingerprint="0" * 64, start_iteration=0, max_iterations=3, world_size=1,
                  params={"train.seed": 0, "train.stages.0.optimizer.lr": 0.01, "model.lidar_backbone.name": "x",
                          "data.root": None, "train.progress": False},
                  recipe_yaml="name: conformance\n")


def example_artefacts(run: LogRun) -> LogArtefacts:
    """A curves picture, a metrics log and a checkpoint path in the run's stage folder."""
    import matplotlib.image
    import numpy as np

    curves, log = run.stage_dir / "curves.png", run.stage_dir / "metrics.jsonl"
    matplotlib.image.imsave(curves, np.linspace(0, 1, 8 * 12 * 3).reshape(8, 12, 3))
    log.write_text('{"event": "end", "iteration": 3}\n', encoding="utf-8")
    return LogArtefacts((curves, log), run.stage_dir / "checkpoint.pt", {"valid/miou": 0.5})


def _session(subject: Subject, run: LogRun) -> LoggerSession:
    session = subject.plugin.start(subject.params, run)
    if not isinstance(session, LoggerSession):
        raise PromiseBroken(f"start() returned {type(session).__name__}, not a pyfu_registry.interfaces.LoggerSession")
    return session


@_check("logger_session", "start, metrics of three steps, artefacts and close run without an error", LOGGER)
def check_logger_session(subject: Subject) -> str:
    with tempfile.TemporaryDirectory(prefix="pyfu-logger-") as folder:
        run = example_run(Path(folder))
        session = _session(subject, run)
        for step in (1, 2, 3):
            session.log_metrics(step, {"train/loss": 3.0 - step / 2, "train/lr": 0.01 / step})
        session.log_metrics(3, {"valid/miou": 0.5})
        session.log_artefacts(example_artefacts(run))
        session.close()
    return f"{type(session).__name__}: start, 4 log_metrics, log_artefacts, close"


@_check("logger_early_close", "a session closed before the stage's end (no artefacts) closes cleanly", LOGGER)
def check_logger_early_close(subject: Subject) -> str:
    with tempfile.TemporaryDirectory(prefix="pyfu-logger-") as folder:
        session = _session(subject, example_run(Path(folder)))
        session.log_metrics(1, {"train/loss": 1.0})
        session.close()
    return "start, log_metrics, close without log_artefacts"
