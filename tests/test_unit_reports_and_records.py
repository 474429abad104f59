"""The conformance report and the study record by hand: each line and summary exactly, what counts
as passed or skipped, a result looked up by name, and study.json's runs kept, replaced, found
again only while their checkpoints exist, and refused when the file is not a study record."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pyfu_registry.conformance.report import CheckResult, ConformanceReport
from pyfu_registry.errors import PyfuError
from pyfu_registry.study.records import RunRecord, StageRecord, StudyRecord, read_runs


def _report() -> ConformanceReport:
    return ConformanceReport("liar", "fusion_block", {"a": 1}, (
        CheckResult("shapes", True, "kept", 0.125),
        CheckResult("batch", False, "got 1, expected 2", 1.5, detail="trace"),
        CheckResult("onnx", True, "onnx is not installed", skipped=True)), input="8 x 4 x 5")


def test_each_result_line_says_pass_fail_or_skip_with_its_time() -> None:
    report = _report()
    assert [r.line() for r in report.results] == [
        "PASS  shapes               kept (0.12 s)",
        "FAIL  batch                got 1, expected 2 (1.50 s)",
        "SKIP  onnx                 onnx is not installed (0.00 s)"]


def test_a_report_fails_on_one_failure_and_counts_skips_apart() -> None:
    report = _report()
    assert not report.passed and [r.name for r in report.failures] == ["batch"]
    assert [r.name for r in report.skipped] == ["onnx"]
    assert report.summary() == "liar: 1 passed, 1 failed, 1 skipped"
    kept = ConformanceReport("ok", "head", {}, (CheckResult("shapes", True, "kept"),))
    assert kept.passed and kept.summary() == "ok: 1 passed, 0 failed"
    assert str(report) == "\n".join(["fusion_block liar params={'a': 1}", *(r.line() for r in report.results),
                                     "liar: 1 passed, 1 failed, 1 skipped"])


def test_a_result_is_found_by_name_or_the_checks_that_ran_are_listed() -> None:
    report = _report()
    assert report.result("batch").message == "got 1, expected 2"
    with pytest.raises(KeyError) as missing:
        report.result("nan")
    assert missing.value.args[0] == "check 'nan' did not run on liar; ran: shapes, batch, onnx"


def test_the_json_form_holds_every_field() -> None:
    data = _report().to_dict()
    assert {k: data[k] for k in ("plugin", "kind", "params", "input", "passed")} == {
        "plugin": "liar", "kind": "fusion_block", "params": {"a": 1}, "input": "8 x 4 x 5", "passed": False}
    assert data["results"][1] == {"name": "batch", "passed": False, "message": "got 1, expected 2", "seconds": 1.5,
                                  "detail": "trace", "skipped": False}


def _run(tmp_path: Path, variant: str = "LF", seed: int = 0, sha: str = "abc", miou: float = 0.5) -> RunRecord:
    checkpoint = tmp_path / f"{variant}-{seed}.pt"
    checkpoint.write_bytes(b"x")
    return RunRecord(variant, seed, [StageRecord("lidar", "f" * 20, False, str(checkpoint))], miou, {"car": 0.75},
                     "fused", sha, 1.5)


def test_a_run_round_trips_through_its_payload(tmp_path: Path) -> None:
    run = _run(tmp_path)
    assert RunRecord.from_payload(json.loads(json.dumps(run.to_payload()))) == run


def test_a_finished_run_is_found_only_with_its_recipe_and_checkpoints(tmp_path: Path) -> None:
    record = StudyRecord("s", "study.yaml", [0, 1], ["LF"], "store")
    run = _run(tmp_path)
    record.replace(run)
    assert record.finished("LF", 0, "abc") is run
    assert record.finished("LF", 0, "changed") is None and record.finished("LF", 1, "abc") is None
    assert record.finished("PyFu", 0, "abc") is None
    Path(run.stages[0].checkpoint).unlink()
    assert record.finished("LF", 0, "abc") is None


def test_replacing_a_run_keeps_the_others_and_puts_the_new_one_last(tmp_path: Path) -> None:
    record = StudyRecord("s", "study.yaml", [0, 1], ["LF", "PyFu"], "store")
    first, other, again = _run(tmp_path), _run(tmp_path, "PyFu"), _run(tmp_path, miou=0.9)
    for run in (first, other, again):
        record.replace(run)
    assert record.runs == [other, again]
    record.replace(_run(tmp_path, seed=1))
    assert [(r.variant, r.seed) for r in record.runs] == [("PyFu", 0), ("LF", 0), ("LF", 1)]


def test_the_record_is_written_whole_and_read_back(tmp_path: Path) -> None:
    record = StudyRecord("s", "study.yaml", [0], ["LF"], "store", complete=True)
    record.replace(_run(tmp_path))
    path = tmp_path / "out" / "study.json"
    path.parent.mkdir()
    record.write(path)
    text = path.read_text()
    assert text.endswith("}\n") and json.loads(text) == {
        "name": "s", "study_file": "study.yaml", "seeds": [0], "variants": ["LF"], "stage_store": "store",
        "complete": True, "runs": [record.runs[0].to_payload()]}
    assert text.startswith('{\n  "name": "s"')  # indented for people
    assert read_runs(path) == record.runs
    assert read_runs(tmp_path / "absent.json") == []


@pytest.mark.parametrize("content", ["not json", '{"runs": [{"variant": "LF"}]}', '{"runs": [1]}'])
def test_a_file_that_is_not_a_study_record_is_refused_naming_it(tmp_path: Path, content: str) -> None:
    path = tmp_path / "study.json"
    path.write_text(content)
    with pytest.raises(PyfuError) as refused:
        read_runs(path)
    assert str(refused.value).startswith(f"{path} is not a study record (")
    assert str(refused.value).endswith("); move it away or choose another --out")


def test_a_record_without_runs_has_none_and_an_unwritable_one_is_named_as_the_study_file(
        tmp_path: Path, read_only_folder) -> None:
    from pyfu_registry.outputs import OutputError

    empty = tmp_path / "study.json"
    empty.write_text('{"name": "s"}')
    assert read_runs(empty) == []
    folder = read_only_folder()
    with pytest.raises(OutputError) as refused:
        StudyRecord("s", "study.yaml", [0], ["LF"], "store").write(folder / "study.json")
    assert str(refused.value).startswith(f"cannot write study file {folder / 'study.json'}: ")
