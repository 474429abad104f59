"""The conformance kit's front door by hand: which checks apply to a kind and how a bad choice is
named, a plugin's parameters and sizes refused with its name, what counts as a plugin, and the
logger kind's two sessions on a logger that records what it is given."""

from __future__ import annotations

from pathlib import Path

import pytest

from pyfu_registry.conformance import CHECKS, checks_for, make_subject, run_checks
from pyfu_registry.errors import PluginError
from pyfu_registry.interfaces import LogArtefacts, Logger, LoggerSession, LogRun, PluginParams
from pyfu_registry.registry import get_registry

from test_registry import Conv1x1


def test_the_checks_of_a_kind_in_order_picked_or_skipped() -> None:
    block = [c.name for c in checks_for("fusion_block")]
    assert block == [c.name for c in CHECKS.values() if c.applies_to("fusion_block")]
    assert "logger_session" not in block and [c.name for c in checks_for("logger")] == [
        "params_schema", "logger_session", "logger_early_close"]
    assert [c.name for c in checks_for("fusion_block", skip=["export"])] == [n for n in block if n != "export"]
    assert [c.name for c in checks_for("fusion_block", names=["export", block[0]])] == ["export", block[0]]
    assert [c.name for c in checks_for("fusion_block", names=["export", block[0]], skip=["export"])] == [block[0]]


@pytest.mark.parametrize("names, skip, message", [
    (None, ["nosuch"], "unknown conformance check 'nosuch'; checks are "),
    (["nosuch"], (), "unknown conformance check 'nosuch'; checks are "),
    (["logger_session"], (), "check 'logger_session' does not apply to a fusion_block"),
])
def test_a_check_that_is_not_one_or_does_not_apply_is_named(names, skip, message) -> None:
    with pytest.raises(ValueError) as refused:
        checks_for("fusion_block", names, skip)
    assert str(refused.value).startswith(message)
    if "checks are" in message:
        assert str(refused.value).endswith(", ".join(CHECKS))


def test_a_subject_is_named_by_its_plugin_with_its_parameters_and_sizes() -> None:
    info = get_registry().get("fusion_block", "irb")
    subject = make_subject(info, {"repeats": 2}, sizes=[(9.0, 11)])
    assert (subject.label, subject.kind, subject.params.repeats, subject.sizes) == ("pyfu-registry:irb",
                                                                                   "fusion_block", 2, ((9, 11),))
    assert make_subject(Conv1x1).label == "conv1x1" and make_subject(Conv1x1()).sizes == ((33, 67), (20, 50))
    with pytest.raises(PluginError) as refused:
        make_subject(info, {"repeats": 0})
    assert str(refused.value).startswith("pyfu-registry:irb: invalid parameters {'repeats': 0}: params.repeats")
    for sizes in ([(0, 5)], [(4, -1)]):
        with pytest.raises(PluginError) as refused:
            make_subject(info, sizes=sizes)
        assert str(refused.value) == f"pyfu-registry:irb: conformance sizes must be positive (h, w) pairs, got {sizes}"


def test_what_is_not_a_plugin_is_refused_by_name() -> None:
    class NeedsArgument(Conv1x1):
        def __init__(self, x) -> None:
            pass

    with pytest.raises(PluginError, match="^plugin class NeedsArgument cannot be instantiated: "):
        make_subject(NeedsArgument)
    with pytest.raises(PluginError) as refused:
        make_subject(3)
    assert str(refused.value) == "3 is not a plugin (a PluginInfo, a Plugin or a Plugin subclass)"
    kindless = Conv1x1()
    kindless.kind = "neck"
    with pytest.raises(PluginError, match="^plugin Conv1x1 has no kind; derive it from one of lidar_backbone, "):
        make_subject(kindless)


class Session(LoggerSession):
    def __init__(self, seen: list) -> None:
        self.seen = seen

    def log_metrics(self, step, metrics) -> None:
        self.seen.append(("metrics", step, dict(metrics)))

    def log_artefacts(self, artefacts: LogArtefacts) -> None:
        import matplotlib.image

        self.seen.append(("artefacts", [p.name for p in artefacts.files], artefacts.checkpoint.name,
                          all(p.is_file() for p in artefacts.files), dict(artefacts.summary)))
        curves, log = artefacts.files
        pixels = matplotlib.image.imread(curves)
        Recording.contents = (log.read_text(encoding="utf-8"), pixels.shape, float(pixels[..., :3].std()) > 0.1)

    def close(self) -> None:
        self.seen.append(("close",))


class Recording(Logger[PluginParams]):
    name = "recording"
    summary = "records"
    seen: list = []
    runs: list[LogRun] = []
    contents: tuple = ()

    def start(self, params, run: LogRun) -> LoggerSession:
        assert isinstance(params, PluginParams), params  # the parsed parameters
        self.runs.append(run)
        self.seen.append(("start", run.stage, run.max_iterations, run.stage_dir.is_dir(),
                          run.stage_dir.parent.parent == run.run_dir))
        return Session(self.seen)


def test_the_logger_checks_run_a_whole_session_and_one_closed_early() -> None:
    Recording.seen, Recording.runs = [], []
    report = run_checks(Recording)
    assert report.passed and [r.name for r in report.results] == ["params_schema", "logger_session",
                                                                  "logger_early_close"]
    assert report.result("logger_session").message == "Session: start, 4 log_metrics, log_artefacts, close"
    assert report.result("logger_early_close").message == "start, log_metrics, close without log_artefacts"
    assert Recording.seen[:7] == [
        ("start", "lidar", 3, True, True), ("metrics", 1, {"train/loss": 2.5, "train/lr": 0.01}),
        ("metrics", 2, {"train/loss": 2.0, "train/lr": 0.005}),
        ("metrics", 3, {"train/loss": 1.5, "train/lr": 0.01 / 3}), ("metrics", 3, {"valid/miou": 0.5}),
        ("artefacts", ["curves.png", "metrics.jsonl"], "checkpoint.pt", True, {"valid/miou": 0.5}), ("close",)]
    assert Recording.seen[7:] == [("start", "lidar", 3, True, True), ("metrics", 1, {"train/loss": 1.0}), ("close",)]
    run = Recording.runs[0]
    assert (run.recipe_name, run.fingerprint, run.start_iteration, run.world_size) == ("conformance", "0" * 64, 0, 1)
    assert run.stage_dir == run.run_dir / "stages" / "lidar" and run.recipe_yaml == "name: conformance\n"
    assert run.params == {"train.seed": 0, "train.stages.0.optimizer.lr": 0.01, "model.lidar_backbone.name": "x",
                          "data.root": None, "train.progress": False}  # every kind of value a recipe has
    log_text, shape, varied = Recording.contents  # read while the session's folder still existed
    assert log_text == '{"event": "end", "iteration": 3}\n' and shape[:2] == (8, 12) and varied
    assert all(not Path(r.run_dir).exists() for r in Recording.runs)  # the temporary folders are gone


def test_a_logger_whose_start_returns_no_session_fails_both_checks_naming_what_it_returned() -> None:
    class Liar(Recording):
        name = "liar"

        def start(self, params, run):
            return {"not": "a session"}

    report = run_checks(Liar)
    assert [r.passed for r in report.results] == [True, False, False]  # its parameters are fine
    assert all(r.message == "start() returned dict, not a pyfu_registry.interfaces.LoggerSession"
               for r in report.results[1:])


def test_several_bad_parameters_are_named_together_with_a_suggestion() -> None:
    info = get_registry().get("fusion_block", "irb")
    with pytest.raises(PluginError) as refused:
        make_subject(info, {"repeats": 0, "kernal": 3})
    message = str(refused.value)
    head, _, problems = message.partition(": params.")
    assert head == "pyfu-registry:irb: invalid parameters {'repeats': 0, 'kernal': 3}"
    assert "; params." in problems and "did you mean 'kernel'" in message


def test_the_report_names_the_input_it_fed() -> None:
    info = get_registry().get("fusion_block", "irb")
    report = run_checks(info, checks=["params_schema"], sizes=[(9, 11)])
    assert report.input == "24ch@2x4: channels 0-7 primary, 8-23 aligned secondary; expected output 16ch@2x4; input 5×3"
    assert report.params["repeats"] == 1 and report.kind == "fusion_block"


def test_a_plugin_without_kind_or_name_and_parameters_that_are_no_mapping() -> None:
    from pyfu_registry.interfaces import FusionBlock, Plugin

    class Bare(Plugin):  # neither a kind base nor a name
        pass

    with pytest.raises(PluginError, match="^plugin Bare has no kind; derive it from one of "):
        make_subject(Bare)

    class Nameless(FusionBlock):
        def build(self, params, input_spec):
            return None

    assert make_subject(Nameless).label == "Nameless"
    info = get_registry().get("fusion_block", "irb")
    with pytest.raises(PluginError, match=r"^pyfu-registry:irb: invalid parameters \[1, 2\]: "):
        make_subject(info, [1, 2])
    assert make_subject(info, sizes=[(1, 1)]).sizes == ((1, 1),)  # one pixel is a size
