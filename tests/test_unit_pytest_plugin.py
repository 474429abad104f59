"""The conformance kit's pytest plugin in in-process pytest sessions (pytester): the node ids it adds,
its marker, the skip option, how a broken promise, a plugin that did not load, a name conflict, a
plugin whose parameters are bad and a skipped check are each reported, and the fixture. The
selection is a stand-in (a conftest replaces ``select_plugins`` for the session) so no plugin
package needs installing; tests/test_conformance.py runs the plugin on installed distributions."""

from __future__ import annotations

from pathlib import Path

import pytest

from pyfu_registry.conformance import pytest_plugin

pytest_plugins = ["pytester"]

CONFTEST = '''
import pytest
from torch import nn

from pyfu_registry.conformance import checks, pytest_plugin
from pyfu_registry.conformance.select import Selection
from pyfu_registry.interfaces import FusionBlock, PluginParams
from pyfu_registry.registry import BrokenPlugin, PluginInfo, get_registry


class Shrinking(FusionBlock[PluginParams]):
    """Declares its input size, returns two pixels less per side."""
    name = "shrinking"

    def build(self, params, input_spec):
        return nn.Conv2d(input_spec.features.channels, input_spec.out_channels, 3)


class Fussy(FusionBlock[PluginParams]):
    name = "fussy"
    conformance_params = {"no_such_parameter": 1}

    def build(self, params, input_spec):
        return nn.Identity()


class Brittle(FusionBlock[PluginParams]):
    """Its parameters cannot even be parsed: not a PluginError, a crash of the plugin's own code."""
    name = "brittle"

    def parse_params(self, raw):
        raise RuntimeError("parse_params crashed")

    def build(self, params, input_spec):
        return nn.Identity()


def _raises_inside(subject):
    raise RuntimeError("inner trouble")


def _info(plugin):
    return PluginInfo("fusion_block", plugin.name, plugin, "mine", "1.0", "conftest")


def _skips(subject):
    raise checks.CheckSkipped("skipped: nothing to do here")


_saved = {}


def pytest_configure(config):
    _saved["select"] = pytest_plugin.select_plugins
    registry = get_registry()
    shrinking, fussy = _info(Shrinking()), _info(Fussy())
    selection = Selection((registry.lookup("irb"), shrinking, fussy),
                          (BrokenPlugin("gone = mine.gone:Gone", "mine", "1.0", "No module named 'mine.gone'"),),
                          ((shrinking, "registered by another distribution too; name it mine:shrinking"),))

    def select(registry, text):
        if text == "bad":
            raise pytest_plugin.PluginError("no plugin named 'bad'")
        if text == "brittle":
            return Selection((_info(Brittle()), shrinking), ())
        return selection

    pytest_plugin.select_plugins = select
    checks.CHECKS["always_skips"] = checks.Check("always_skips", "skips", _skips, ("fusion_block",))
    if config.getoption("pyfu_conformance") == "brittle":
        checks.CHECKS["raises_inside"] = checks.Check("raises_inside", "never raises", _raises_inside, ("fusion_block",))


def pytest_unconfigure(config):
    pytest_plugin.select_plugins = _saved["select"]
    checks.CHECKS.pop("always_skips", None)
    checks.CHECKS.pop("raises_inside", None)
'''


@pytest.fixture
def session(pytester: pytest.Pytester) -> pytest.Pytester:
    pytester.makeconftest(CONFTEST)
    pytester.makepyfile("def test_mine():\n    pass\n")
    return pytester


def _generated(result) -> list[str]:
    return [line for line in result.outlines if line.startswith(f"{pytest_plugin.SUITE}::")]


def test_the_suite_holds_an_item_per_plugin_and_check_then_the_broken_and_the_conflicts(session) -> None:
    from pyfu_registry.conformance import checks_for

    result = session.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=mine", "--collect-only", "-q")
    names = [c.name for c in checks_for("fusion_block")] + ["always_skips"]  # the conftest's check comes last
    assert _generated(result) == (
        [f"pyfu-conformance::pyfu-registry:irb::{n}" for n in names]
        + [f"pyfu-conformance::mine:shrinking::{n}" for n in names]
        + [f"pyfu-conformance::mine:fussy::{n}" for n in names]
        + ["pyfu-conformance::mine:gone", "pyfu-conformance::mine:shrinking[unique_name]"])
    assert any(line.endswith("::test_mine") for line in result.outlines)  # next to what pytest collects
    skipped = session.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=mine",
                                "--pyfu-conformance-skip= export, ,always_skips", "--collect-only", "-q")
    assert len(_generated(skipped)) == 3 * (len(names) - 2) + 2
    assert not any(line.endswith(("::export", "::always_skips")) for line in _generated(skipped))


def test_each_kind_of_failure_is_reported_in_its_own_words(session) -> None:
    result = session.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=mine", "-k",
                               "shrinking and output_shapes or gone or unique_name or fussy and freeze or "
                               "irb and always_skips", "-rs")
    result.assert_outcomes(failed=4, skipped=1, deselected=result.parseoutcomes()["deselected"])
    text = "\n".join(result.outlines)
    from pyfu_registry.conformance import CHECKS

    assert f"mine:shrinking broke '{CHECKS['output_shapes'].promise}':" in text
    assert "got 16 channels 15×15" in text
    assert "plugin could not be registered: gone = mine.gone:Gone (from mine 1.0): No module named 'mine.gone'" in text
    assert ("plugin name is not unique: fusion_block mine:shrinking: registered by another distribution too; "
            "name it mine:shrinking") in text
    assert f"mine:fussy broke '{CHECKS['freeze'].promise}':" in text
    assert "fussy: invalid parameters {'no_such_parameter': 1}" in text
    assert "skipped: nothing to do here" in text
    # The failure headers name the plugin and the check (reportinfo), not a Python location.
    for header in ("mine:shrinking [output_shapes]", "mine gone = mine.gone:Gone [loads]", "mine:shrinking [unique_name]"):
        assert any(header in line and line.startswith("_") for line in result.outlines), header
    assert "Traceback" not in text and "raise ConformanceFailure" not in text


def test_the_generated_items_carry_the_marker_and_a_real_check_passes(session) -> None:
    result = session.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=mine", "-m", "not pyfu_conformance")
    result.assert_outcomes(passed=1, deselected=result.parseoutcomes()["deselected"])
    result = session.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=mine", "-k", "irb and static_spec")
    result.assert_outcomes(passed=1, deselected=result.parseoutcomes()["deselected"])
    markers = session.runpytest("--markers")
    assert "@pytest.mark.pyfu_conformance: a generated pyfu plugin conformance check" in "\n".join(markers.outlines)


def test_a_bad_selection_or_skip_is_a_usage_error_naming_the_option(session) -> None:
    result = session.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=bad")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    assert "--pyfu-conformance=bad: no plugin named 'bad'" in "\n".join(result.errlines)
    result = session.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=mine", "--pyfu-conformance-skip=speed",
                               "--collect-only")
    assert result.ret == pytest.ExitCode.USAGE_ERROR
    assert "--pyfu-conformance-skip: unknown conformance check 'speed'" in "\n".join(result.errlines)
    assert "Traceback" not in "\n".join(result.outlines + result.errlines)
    plain = session.runpytest("-p", "no:cacheprovider", "--collect-only", "-q")
    assert _generated(plain) == [] and plain.ret == pytest.ExitCode.OK


def test_the_fixture_returns_the_report_or_fails_with_it_and_no_traceback(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(
        """
        from torch import nn
        from pyfu_registry.interfaces import FusionBlock, PluginParams
        from pyfu_registry.registry import get_registry

        class Shrinking(FusionBlock[PluginParams]):
            name = "shrinking"

            def build(self, params, input_spec):
                return nn.Conv2d(input_spec.features.channels, input_spec.out_channels, 3)

        def test_by_name_and_kind(pyfu_conformance):
            report = pyfu_conformance("irb", {"repeats": 1}, kind="fusion_block", checks=["static_spec"])
            assert report.passed and [r.name for r in report.results] == ["static_spec"]

        def test_by_info(pyfu_conformance):
            report = pyfu_conformance(get_registry().lookup("irb"), checks=["freeze"], sizes=[(9, 7)])
            assert report.passed

        def test_mine(pyfu_conformance):
            pyfu_conformance(Shrinking(), checks=["output_shapes"])
        """
    )
    result = pytester.runpytest("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2, failed=1)
    text = "\n".join(result.outlines)
    assert "got 16 channels 15×15" in text and "pyfu_conformance(Shrinking()" not in text


def test_a_plugin_class_without_a_source_file_is_reported_as_unknown() -> None:
    assert pytest_plugin._source(int) == "<unknown>"
    assert pytest_plugin._source(pytest_plugin.ConformanceItem) == Path(pytest_plugin.__file__)


def test_a_check_that_raises_shows_its_message_then_the_traceback_and_a_crash_of_the_plugin_is_pytests_own(session) -> None:
    result = session.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=brittle", "-k",
                               "shrinking and raises_inside or brittle and static_spec")
    result.assert_outcomes(failed=2, deselected=result.parseoutcomes()["deselected"])
    lines = result.outlines
    raised = next(i for i, line in enumerate(lines) if "never raises: raised RuntimeError: inner trouble" in line)
    assert lines[raised + 1] == "Traceback (most recent call last):"
    text = "\n".join(lines)
    assert "RuntimeError: parse_params crashed" in text and "broke" not in text.split("brittle")[-1].split("\n")[0]


def test_the_options_and_their_help_are_listed_under_their_own_group(pytester: pytest.Pytester) -> None:
    text = " ".join(" ".join(pytester.runpytest("--help").outlines).split())
    assert "pyfu plugin conformance: --pyfu-conformance=SELECTION run the pyfu conformance checks, one test per (plugin, " \
           "check), on 'all' installed plugins, on the plugins of comma-separated distributions, or on plugin names / " \
           "dist:name --pyfu-conformance-skip=CHECKS comma-separated conformance checks to leave out, e.g. 'export' " \
           "(the slowest)" in text


def test_a_reported_item_points_at_the_plugins_source_file(session) -> None:
    import xml.etree.ElementTree as ElementTree

    session.runpytest("-p", "no:cacheprovider", "--pyfu-conformance=mine", "-k", "shrinking and static_spec or unique_name",
                      "--junitxml=report.xml", "-o", "junit_family=xunit1")
    cases = {case.get("name"): case.get("file") for case in ElementTree.parse(session.path / "report.xml").iter("testcase")}
    assert cases["static_spec"] == "conftest.py" and cases["mine:shrinking[unique_name]"] == "conftest.py"

