"""pytest plugin of the conformance kit, registered through the ``pytest11`` entry point.

``pytest --pyfu-conformance=SELECTION`` adds one test per (plugin, check) to the session,
under a ``pyfu-conformance`` node, next to whatever else pytest collects. SELECTION is
``all``, or comma-separated distribution names (every plugin of that distribution, and its
broken entry points as failures), plugin names, or ``dist:name``; ``--pyfu-conformance-skip=export`` leaves checks out. Without the option the
plugin adds nothing. The ``pyfu_conformance`` fixture runs the checks from an author's own
test::

    def test_my_backbone(pyfu_conformance):
        pyfu_conformance("my_backbone", {"width": 8})
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Generator, Mapping
from pathlib import Path
from typing import Any

import pytest

from ..errors import PluginError
from ..registry import BrokenPlugin, PluginInfo, get_registry
from . import ConformanceReport, checks_for, make_subject, require_known_checks, run_checks, select_plugins
from .checks import Check, Subject
from .select import Selection

OPTION = "--pyfu-conformance"
SKIP_OPTION = "--pyfu-conformance-skip"
SUITE = "pyfu-conformance"
MARKER = "pyfu_conformance"


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("pyfu", "pyfu plugin conformance")
    group.addoption(
        OPTION, dest="pyfu_conformance", default=None, metavar="SELECTION",
        help="run the pyfu conformance checks, one test per (plugin, check), on 'all' installed plugins, "
             "on the plugins of comma-separated distributions, or on plugin names / dist:name",
    )
    group.addoption(
        SKIP_OPTION, dest="pyfu_conformance_skip", default="", metavar="CHECKS",
        help="comma-separated conformance checks to leave out, e.g. 'export' (the slowest)",
    )


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"{MARKER}: a generated pyfu plugin conformance check")


@pytest.hookimpl(wrapper=True)
def pytest_make_collect_report(
    collector: pytest.Collector,
) -> Generator[None, pytest.CollectReport, pytest.CollectReport]:
    """Append the conformance suite to the session's top-level nodes when the option is given."""
    report = yield
    selection = collector.config.getoption("pyfu_conformance")
    if selection and isinstance(collector, pytest.Session) and report.passed:
        skip = _skipped_checks(collector.config)
        try:
            chosen = select_plugins(get_registry(), selection)
        except PluginError as error:
            raise pytest.UsageError(f"{OPTION}={selection}: {error}") from None
        report.result.append(ConformanceSuite.from_parent(collector, name=SUITE, nodeid=SUITE, chosen=chosen, skip=skip))
    return report


def _skipped_checks(config: pytest.Config) -> tuple[str, ...]:
    """The checks ``--pyfu-conformance-skip`` names; an unknown one is a usage error before anything
    is collected (raised while collecting a plugin it would be an error per plugin, with a traceback)."""
    skip = tuple(n.strip() for n in config.getoption("pyfu_conformance_skip").split(",") if n.strip())
    try:
        require_known_checks(skip)
    except ValueError as error:
        raise pytest.UsageError(f"{SKIP_OPTION}: {error}") from None
    return skip


class ConformanceSuite(pytest.Collector):
    """The selected plugins, one collector each, and one failing item per broken entry point."""

    def __init__(self, *, chosen: Selection, skip: tuple[str, ...] = (), **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.chosen, self.skip = chosen, skip

    def collect(self) -> list[pytest.Item | pytest.Collector]:
        nodes: list[pytest.Item | pytest.Collector] = [
            PluginChecks.from_parent(self, name=info.qualified_name, info=info) for info in self.chosen.plugins
        ]
        nodes += [BrokenPluginItem.from_parent(self, name=f"{b.distribution}:{b.entry_point.split(' ')[0]}",
                                               broken=b) for b in self.chosen.broken]
        nodes += [NameConflictItem.from_parent(self, name=f"{info.qualified_name}[unique_name]", info=info, note=note)
                  for info, note in self.chosen.name_conflicts]
        return nodes


class PluginChecks(pytest.Collector):
    """One plugin: an item per check that applies to its kind."""

    def __init__(self, *, info: PluginInfo, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.info = info
        self._subject: Subject | None = None

    def subject(self) -> Subject:
        """Parsed once for all the plugin's items; bad ``conformance_params`` fail each item."""
        if self._subject is None:
            self._subject = make_subject(self.info)
        return self._subject

    def collect(self) -> list[pytest.Item]:
        assert isinstance(self.parent, ConformanceSuite)
        chosen = checks_for(self.info.kind, skip=self.parent.skip)
        return [ConformanceItem.from_parent(self, name=c.name, check=c) for c in chosen]


class ConformanceFailure(Exception):
    """A check found a broken promise (its message) or the plugin could not be set up."""


class ConformanceItem(pytest.Item):
    """One (plugin, check) pair; fails with the check's message."""

    def __init__(self, *, check: Check, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.check = check
        self.add_marker(MARKER)

    def runtest(self) -> None:
        parent = self.parent
        assert isinstance(parent, PluginChecks)
        try:
            subject = parent.subject()
        except PluginError as error:
            raise ConformanceFailure(str(error)) from None
        result = self.check(subject)
        if result.skipped:
            pytest.skip(result.message)
        if not result.passed:
            raise ConformanceFailure("\n".join(filter(None, [result.message, result.detail])))

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None) -> str:
        if isinstance(excinfo.value, ConformanceFailure):
            return f"{self.parent.name} broke '{self.check.promise}':\n{excinfo.value}"
        return super().repr_failure(excinfo, style)

    def reportinfo(self) -> tuple[Path | str, int | None, str]:
        assert isinstance(self.parent, PluginChecks)
        return _source(type(self.parent.info.plugin)), None, f"{self.parent.name} [{self.check.name}]"


class BrokenPluginItem(pytest.Item):
    """An entry point of a selected distribution that failed to load: always a failure."""

    def __init__(self, *, broken: BrokenPlugin, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.broken = broken
        self.add_marker(MARKER)

    def runtest(self) -> None:
        raise ConformanceFailure(str(self.broken))

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None) -> str:
        return f"plugin could not be registered: {excinfo.value}"

    def reportinfo(self) -> tuple[Path | str, int | None, str]:
        return self.path, None, f"{self.broken.distribution} {self.broken.entry_point} [loads]"


class NameConflictItem(pytest.Item):
    """A selected plugin whose (kind, name) another distribution registers: a failure that says
    how recipes must name it (the project's own plugins keep their bare names)."""

    def __init__(self, *, info: PluginInfo, note: str, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.info, self.note = info, note
        self.add_marker(MARKER)

    def runtest(self) -> None:
        raise ConformanceFailure(f"{self.info.kind} {self.info.qualified_name}: {self.note}")

    def repr_failure(self, excinfo: pytest.ExceptionInfo[BaseException], style: Any = None) -> str:
        return f"plugin name is not unique: {excinfo.value}"

    def reportinfo(self) -> tuple[Path | str, int | None, str]:
        return _source(type(self.info.plugin)), None, f"{self.info.qualified_name} [unique_name]"


def _source(obj: type) -> Path | str:
    try:
        return Path(inspect.getsourcefile(obj) or "")
    except TypeError:
        return "<unknown>"


@pytest.fixture
def pyfu_conformance() -> Callable[..., ConformanceReport]:
    """Run the conformance checks from a test; fails the test with the report when one fails.

    Call it with a plugin name (``name`` or ``dist:name``), a registry ``PluginInfo``, a plugin
    instance or a plugin class, optional ``params`` and the keywords of ``run_checks``
    (``sizes``, ``checks``); it returns the :class:`ConformanceReport`.
    """

    def conform(plugin: Any, params: Mapping[str, Any] | None = None, *, kind: str | None = None,
                **options: Any) -> ConformanceReport:
        if isinstance(plugin, str):
            plugin = get_registry().lookup(plugin, kind)
        report = run_checks(plugin, params, **options)
        if not report.passed:
            pytest.fail(str(report), pytrace=False)
        return report

    return conform

