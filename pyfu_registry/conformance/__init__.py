"""The conformance kit: does a plugin's module do what its static side declares?

``run_checks(plugin)`` builds the plugin with small parameters (its optional
``conformance_params`` class attribute, or the defaults), feeds it small inputs, a batch of
two at each of two odd sizes (33×67 and 20×50, whose taps are not square), and runs every
check of :data:`CHECKS` that applies to its kind: declared vs actual channels, strides and
ceil-rule sizes, output dtype, finite outputs, inputs left alone, gradients, eval
determinism and batch independence, freezing, state_dict round trip, bf16 autocast,
export (dynamic batch, onnxruntime) and the parameter schema. The same checks run from
``pyfu check-plugin NAME`` and from ``pytest --pyfu-conformance=DIST``.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import Any

from pydantic import ValidationError

from ..errors import PluginError
from ..interfaces import KINDS, Plugin, PluginParams
from ..registry import PluginInfo
from ..specs import Size
from . import logger_checks  # noqa: F401 - registers the logger kind's checks in CHECKS
from .checks import CHECKS, Check, CheckSkipped, PromiseBroken, Subject
from .inputs import REFERENCE_SIZES, default_input_spec, input_summary
from .report import CheckResult, ConformanceReport
from .select import select_plugins

__all__ = [
    "CHECKS", "Check", "CheckResult", "CheckSkipped", "ConformanceReport", "PromiseBroken", "checks_for",
    "make_subject", "require_known_checks", "run_checks", "select_plugins",
]

PluginLike = PluginInfo | Plugin | type[Plugin]


def require_known_checks(names: Iterable[str]) -> None:
    """ValueError naming the first of ``names`` that is not a conformance check (in sorted order)."""
    unknown = sorted(set(names) - set(CHECKS))
    if unknown:
        raise ValueError(f"unknown conformance check {unknown[0]!r}; checks are {', '.join(CHECKS)}")


def checks_for(kind: str, names: Iterable[str] | None = None, skip: Iterable[str] = ()) -> list[Check]:
    """The checks that apply to ``kind``, in order; ``names`` picks some, ``skip`` leaves some out
    (ValueError for a name that is not a check)."""
    skipped = set(skip)
    require_known_checks(skipped)
    if names is None:
        return [c for c in CHECKS.values() if c.applies_to(kind) and c.name not in skipped]
    chosen = []
    for name in names:
        require_known_checks([name])
        if not CHECKS[name].applies_to(kind):
            raise ValueError(f"check {name!r} does not apply to a {kind}")
        if name not in skipped:
            chosen.append(CHECKS[name])
    return chosen


def make_subject(
    plugin: PluginLike, params: Mapping[str, Any] | PluginParams | None = None, *, sizes: Sequence[Size] | None = None,
) -> Subject:
    """The plugin under test with parsed parameters; :class:`PluginError` names it when they are bad."""
    label, instance = _unwrap(plugin)
    raw = getattr(instance, "conformance_params", {}) if params is None else params
    try:
        parsed = instance.parse_params(raw)
    except ValidationError as error:
        from ..recipe.loader import param_problems

        problems = "; ".join(str(p) for p in param_problems(error, instance.Params, ("params",)))
        raise PluginError(f"{label}: invalid parameters {dict(raw) if isinstance(raw, Mapping) else raw}: "
                          f"{problems}") from None
    chosen = tuple((int(h), int(w)) for h, w in (sizes or REFERENCE_SIZES))
    if not chosen or min(min(s) for s in chosen) < 1:
        raise PluginError(f"{label}: conformance sizes must be positive (h, w) pairs, got {sizes}")
    return Subject(label, instance, parsed, default_input_spec(instance.kind), chosen)


def run_checks(
    plugin_info_or_plugin: PluginLike, params: Mapping[str, Any] | PluginParams | None = None, *,
    sizes: Sequence[Size] | None = None, checks: Iterable[str] | None = None, skip: Iterable[str] = (),
) -> ConformanceReport:
    """Run the conformance checks (all that apply, or the named ``checks``) on one plugin.

    ``plugin_info_or_plugin`` is a registry :class:`PluginInfo`, a plugin instance or a plugin
    class; ``params`` default to the plugin's ``conformance_params`` (else its defaults);
    ``sizes`` are the reference input sizes (default 33×67 and 20×50); ``skip`` names checks
    to leave out (``export`` is the slow one). A broken promise is a
    failed result in the report, never an exception; bad parameters raise :class:`PluginError`.
    """
    subject = make_subject(plugin_info_or_plugin, params, sizes=sizes)
    results = tuple(check(subject) for check in checks_for(subject.kind, checks, skip))
    return ConformanceReport(subject.label, subject.kind, subject.params.model_dump(mode="json"), results,
                             input_summary(subject.input_spec, subject.sizes))


def _unwrap(plugin: PluginLike) -> tuple[str, Plugin]:
    if isinstance(plugin, PluginInfo):
        return plugin.qualified_name, plugin.plugin
    if isinstance(plugin, type) and issubclass(plugin, Plugin):
        try:
            plugin = plugin()
        except TypeError as error:
            raise PluginError(f"plugin class {plugin.__name__} cannot be instantiated: {error}") from None
    if not isinstance(plugin, Plugin):
        raise PluginError(f"{plugin!r} is not a plugin (a PluginInfo, a Plugin or a Plugin subclass)")
    if getattr(plugin, "kind", None) not in KINDS:
        raise PluginError(f"plugin {type(plugin).__name__} has no kind; derive it from one of {', '.join(KINDS)}")
    return getattr(plugin, "name", type(plugin).__name__), plugin
