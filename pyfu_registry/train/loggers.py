"""The recipe's ``train.loggers`` as one callback of the stage loop, on rank 0 only.

Each logger plugin opens a :class:`~pyfu_registry.interfaces.LoggerSession` per stage run; the
callback hands it the stage's parameters and recipe, the scalar metrics of every logging window
and validation, and the curves, metrics log and checkpoint at the end. A logger that raises is
named in one line on stderr and dropped for the rest of the stage: a logging back end never
stops training.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from ..interfaces import LogArtefacts, LoggerSession, LogRun
from .callbacks import Callback

if TYPE_CHECKING:
    from .engine import StageRunner
    from .state import StageState


def flat_params(data: Any, prefix: str = "") -> dict[str, str | int | float | bool | None]:
    """A nested recipe dump as dotted paths with scalar values (list items by index, ``train.stages.0.name``:
    characters every back end accepts in a parameter name)."""
    if isinstance(data, Mapping):
        out: dict[str, Any] = {}
        for key, value in data.items():
            out.update(flat_params(value, f"{prefix}.{key}" if prefix else str(key)))
        return out
    if isinstance(data, (list, tuple)):
        if not data or all(not isinstance(v, (Mapping, list, tuple)) for v in data):
            return {prefix: str(list(data))}
        out = {}
        for i, value in enumerate(data):
            out.update(flat_params(value, f"{prefix}.{i}"))
        return out
    return {prefix: data}


@dataclass
class _Active:
    """A logger of the recipe with its open session (None once it failed)."""

    name: str
    session: LoggerSession | None


class LoggerCallback(Callback):
    """Opens every ``train.loggers`` entry at the stage's start; feeds metrics and artefacts; closes them."""

    def __init__(self, runner: StageRunner) -> None:
        self.runner = runner
        self.active: list[_Active] = []
        self._valid_logged: int | None = None

    # -- moments of the stage loop --------------------------------------------------------------

    def before_stage(self, state: StageState) -> None:
        from ..recipe.loader import dump_recipe
        from ..registry import get_registry

        runner = self.runner
        recipe = runner.recipe
        run = LogRun(recipe_name=recipe.name, stage=runner.config.name, run_dir=runner.log_dir,
                     stage_dir=runner.dir, fingerprint=runner.fingerprint.digest, start_iteration=state.iteration,
                     max_iterations=state.max_iterations, world_size=runner.ctx.world_size,
                     params=flat_params(recipe.model_dump(mode="json")), recipe_yaml=dump_recipe(recipe))
        registry = get_registry()
        for ref in recipe.train.loggers:
            entry = _Active(ref.name, None)
            self.active.append(entry)

            def start(ref=ref) -> LoggerSession:
                info = registry.get("logger", ref.name)
                return info.plugin.start(info.plugin.parse_params(ref.params), run)

            entry.session = self._guard(entry, "start", start)
        self._valid_logged = state.valid.get("iteration") if state.valid else None

    def after_step(self, state: StageState) -> None:
        metrics: dict[str, float] = {}
        window = state.last_window
        if window is not None and state.last_window_iteration == state.iteration:
            metrics.update({"train/loss": window.loss, "train/lr": state.schedule.lr(),
                            "train/samples_per_s": window.samples_per_s})
        metrics.update(self._new_validation(state))
        if metrics:
            self._each("log_metrics", lambda s: s.log_metrics(state.iteration, metrics))

    def after_stage(self, state: StageState) -> None:
        runner = self.runner
        final = self._new_validation(state)
        if final:
            self._each("log_metrics", lambda s: s.log_metrics(state.iteration, final))
        files = tuple(p for p in (runner.dir / "curves.png", runner.dir / "metrics.jsonl") if p.is_file())
        summary = {"valid/miou": float(state.valid["miou"])} if state.valid.get("miou") is not None else {}
        artefacts = LogArtefacts(files, runner.ckpt_path, summary)
        self._each("log_artefacts", lambda s: s.log_artefacts(artefacts))

    def close(self, state: StageState) -> None:
        self._each("close", lambda s: s.close())
        self.active = []

    # -- helpers --------------------------------------------------------------------------------

    def _new_validation(self, state: StageState) -> dict[str, float]:
        """``valid/miou`` when a validation ran since the last one logged."""
        valid = state.valid or {}
        if valid.get("miou") is None or valid.get("iteration") == self._valid_logged:
            return {}
        self._valid_logged = valid.get("iteration")
        return {"valid/miou": float(valid["miou"])}

    def _each(self, what: str, call: Callable[[LoggerSession], Any]) -> None:
        for entry in self.active:
            if entry.session is not None:
                session = entry.session
                self._guard(entry, what, lambda: call(session))

    def _guard(self, entry: _Active, what: str, call: Callable[[], Any]) -> Any:
        """``call()``; on any error, one line naming the logger, and the logger is dropped."""
        try:
            return call()
        except Exception as error:  # noqa: BLE001 - a logging back end must never stop training
            message = " ".join(str(error).split()) or type(error).__name__
            print(f"pyfu: logger {entry.name!r} failed in {what} ({type(error).__name__}: {message[:300]}); "
                  f"stage {self.runner.config.name!r} continues without it", file=sys.stderr, flush=True)
            session, entry.session = entry.session, None
            if session is not None and what != "close":
                try:
                    session.close()  # release what it holds; its own failure was reported above
                except Exception:  # noqa: BLE001, S110
                    pass
            return None
