"""``pyfu check-plugin NAME``: run the conformance suite on one installed plugin.

Exit status: 0 when every check passes, 1 when one fails, 2 for an unknown plugin or bad
parameters (a :class:`~pyfu_registry.errors.PluginError`, printed by ``main``).
"""

from __future__ import annotations

import argparse
import json

from ..errors import PluginError
from ..kinds import KINDS
from ._common import print_json

EXIT_FAILED = 1


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``check-plugin`` command."""
    parser = subparsers.add_parser(
        "check-plugin", help="run the conformance suite on one plugin",
        description="Build the plugin with small parameters (its conformance_params, with --params merged "
        "over them) and check, on a batch of 2 at two odd input sizes (33x67 and 20x50), that it keeps its "
        "declared specs: channels, strides and ceil-rule sizes, output dtype, finite outputs, inputs left alone, "
        "gradients, eval determinism and batch independence, freezing, state_dict round trip, bf16 autocast, "
        "export (torch.export with a dynamic batch, onnxruntime at batch 3; skipped without the export extra) "
        "and the parameter schema. Exit 0 if all pass, 1 if one fails, 2 for an unknown plugin or bad params.",
    )
    parser.add_argument("name", help="plugin name or dist:name")
    parser.add_argument("--kind", choices=KINDS, help="disambiguate a name used by several kinds")
    parser.add_argument("--params", metavar="JSON", help='plugin parameters as a JSON object, merged over the '
                        'plugin\'s conformance_params, e.g. \'{"width": 8}\'')
    parser.add_argument("--skip", action="append", default=[], metavar="CHECK",
                        help="leave out a check (repeatable), e.g. --skip export, the slowest")
    parser.add_argument("--json", action="store_true", help="print the report as JSON")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..conformance import run_checks  # here, not at start-up of every command (nor torch)
    from ..registry import get_registry

    info = get_registry().lookup(args.name, args.kind)
    params = None
    if args.params is not None:
        try:
            params = json.loads(args.params)
        except json.JSONDecodeError as error:
            raise PluginError(f"{info.qualified_name}: --params is not valid JSON: {error}") from None
        if not isinstance(params, dict):
            raise PluginError(f"{info.qualified_name}: --params must be a JSON object, got {args.params!r}")
        params = {**info.plugin.conformance_params, **params}
    try:
        report = run_checks(info, params, skip=args.skip)
    except ValueError as error:  # an unknown --skip name
        raise PluginError(f"{info.qualified_name}: --skip: {error}") from None
    note = get_registry().conflict_note(info)
    if args.json:
        print_json({**report.to_dict(), "name_note": note})
    else:
        print(f"{info.kind} {info.qualified_name} {info.version} ({info.module})")
        print(f"params: {json.dumps(report.params)}")
        print(f"input: {report.input}")
        if note:
            print(f"name: {note}")
        for result in report.results:
            print(result.line())
        print(report.summary())
    return 0 if report.passed else EXIT_FAILED
