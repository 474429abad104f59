"""Logger ``tensorboard``: event files through ``torch.utils.tensorboard`` (extra ``tensorboard``)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from pydantic import Field

from pyfu_registry.hookspecs import hookimpl
from pyfu_registry.interfaces import LogArtefacts, Logger, LoggerSession, LogRun, PluginParams

from . import require



class TensorBoardParams(PluginParams):
    log_dir: str | None = Field(None, description="event-file folder (default: <stage folder>/tensorboard)")
    flush_secs: int = Field(30, ge=1, description="how often the writer flushes to disk")


class TensorBoardSession(LoggerSession):
    """One ``SummaryWriter`` per stage run: scalars per step, the recipe and curves as text and image."""

    def __init__(self, writer, run: LogRun) -> None:  # noqa: ANN001 - torch's SummaryWriter
        self.writer = writer
        table = "\n".join(f"| {key} | {value} |" for key, value in sorted(run.params.items()))
        writer.add_text("recipe", "```yaml\n" + run.recipe_yaml + "\n```", global_step=run.start_iteration)
        writer.add_text("params", "| parameter | value |\n|---|---|\n" + table, global_step=run.start_iteration)

    def log_metrics(self, step: int, metrics: Mapping[str, float]) -> None:
        for key, value in metrics.items():
            self.writer.add_scalar(key, float(value), global_step=step)

    def log_artefacts(self, artefacts: LogArtefacts) -> None:
        import matplotlib.image

        self.writer.add_text("checkpoint", str(artefacts.checkpoint))
        for path in artefacts.files:
            if path.suffix == ".png":
                image = matplotlib.image.imread(str(path))[..., :3]
                self.writer.add_image(path.stem, image, dataformats="HWC")

    def close(self) -> None:
        self.writer.close()


class TensorBoardLogger(Logger[TensorBoardParams]):
    name = "tensorboard"
    summary = "TensorBoard event files (scalars, recipe, curves); needs the tensorboard extra"

    def start(self, params: TensorBoardParams, run: LogRun) -> TensorBoardSession:
        require("tensorboard", "tensorboard")
        from torch.utils.tensorboard import SummaryWriter

        log_dir = Path(params.log_dir) if params.log_dir else run.stage_dir / "tensorboard"
        return TensorBoardSession(SummaryWriter(str(log_dir), flush_secs=params.flush_secs), run)


@hookimpl
def pyfu_plugins() -> list[type]:
    return [TensorBoardLogger]
