"""``pyfu plugins list | show | doctor | new``: what is installed, what it accepts, what is broken,
and the skeleton of a new plugin package."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..kinds import DISABLE_ENV, KINDS
from ._common import format_table, print_json

if TYPE_CHECKING:
    from ..registry import PluginInfo

# The registry (and with it torch) is imported by the commands that use it: `--help` and argument
# errors finish without torch.


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("plugins", help="list, show and diagnose installed plugins; scaffold a new one",
                                   description="Inspect the plugins registered through the pyfu.plugins entry points.")
    commands = parser.add_subparsers(dest="plugins_command", metavar="COMMAND", required=True)
    listing = commands.add_parser("list", help="list registered plugins")
    listing.add_argument("--kind", choices=KINDS, help="only plugins of this kind")
    listing.add_argument("--json", action="store_true", help="machine-readable output")
    listing.set_defaults(func=_list)
    show = commands.add_parser("show", help="kind, distribution, version, summary and parameters of a plugin")
    show.add_argument("name", help="plugin name or dist:name")
    show.add_argument("--kind", choices=KINDS, help="disambiguate a name used by several kinds")
    show.add_argument("--json", action="store_true", help="machine-readable output (with the JSON Schema)")
    show.set_defaults(func=_show)
    doctor = commands.add_parser("doctor", help="report broken, conflicting, shadowed and disabled plugins (exit 1 if "
                                 "any is broken or conflicting; a name shadowed by a built-in is a warning)")
    doctor.add_argument("--json", action="store_true", help="machine-readable output")
    doctor.set_defaults(func=_doctor)
    new = commands.add_parser("new", help="write the skeleton of a plugin package (installs and passes check-plugin)",
                              description="Write a plugin package: pyproject.toml with the pyfu.plugins entry point, "
                                          "the plugin file, a conformance test and a README.")
    new.add_argument("kind", choices=KINDS, help="plugin kind")
    new.add_argument("name", help="plugin name (a lower-case Python identifier)")
    new.add_argument("--out", type=Path, help="folder to create (absent or empty; default ./pyfu-NAME)")
    new.set_defaults(func=_new)


def _describe(info: PluginInfo, note: str = "") -> dict:
    return {"kind": info.kind, "name": info.name, "qualified_name": info.qualified_name,
            "distribution": info.distribution, "version": info.version, "module": info.module,
            "api_version": info.plugin.api_version, "summary": info.summary, "name_note": note}


def _list(args: argparse.Namespace) -> int:
    from ..registry import get_registry

    registry = get_registry()
    infos = registry.all(args.kind)
    counts = {"broken": len(registry.broken), "conflicting": len(registry.conflicts()),
              "disabled": len(registry.disabled) + len(registry.disabled_entry_points)}
    if args.json:
        print_json({"plugins": [_describe(i, registry.conflict_note(i)) for i in infos], **counts})
        return 0
    # a plugin whose bare name means another one is marked: recipes must use its qualified name
    rows = [(i.kind, i.name + (" (shadowed)" if registry.conflict_note(i).startswith("shadowed") else
                               " (conflict)" if registry.conflict_note(i).startswith("conflicts") else ""),
             f"{i.distribution} {i.version}", i.summary) for i in infos]
    print(format_table(("kind", "name", "distribution", "summary"), rows))
    if any(counts.values()):
        print(f"\n{counts['broken']} broken, {counts['conflicting']} conflicting, {counts['disabled']} disabled: "
              f"see `pyfu plugins doctor`")
    return 0


#: How a pydantic constraint reads in the bounds column.
BOUND_SYMBOLS = {"ge": ">=", "gt": ">", "le": "<=", "lt": "<", "min_length": "min length", "max_length": "max length",
                 "multiple_of": "multiple of"}


def parameter_bounds(field: Any) -> str:
    """A field's constraints (``>= 1, < 10``) from its metadata, empty when it has none."""
    bounds = []
    for constraint in field.metadata:
        for attribute, symbol in BOUND_SYMBOLS.items():
            value = getattr(constraint, attribute, None)
            if value is not None:
                bounds.append(f"{symbol} {value}")
    return ", ".join(bounds)


def parameter_rows(info: PluginInfo) -> list[tuple[str, str, str, str, str]]:
    """One row per parameter: name, type, default, bounds, description."""
    rows = []
    for name, field in info.plugin.Params.model_fields.items():
        annotation = (field.annotation.__name__ if isinstance(field.annotation, type)
                      else str(field.annotation).replace("typing.", ""))
        default = "required" if field.is_required() else repr(field.get_default(call_default_factory=True))
        rows.append((name, annotation, default, parameter_bounds(field), field.description or ""))
    return rows


def _show(args: argparse.Namespace) -> int:
    from ..registry import get_registry

    registry = get_registry()
    info = registry.lookup(args.name, args.kind)
    described = _describe(info, registry.conflict_note(info))
    if args.json:
        print_json({**described, "params_schema": info.plugin.Params.model_json_schema()})
        return 0
    for key, value in described.items():
        if key != "name_note" or value:  # the note only when the bare name is shadowed or in conflict
            print(f"{key + ':':<16}{value}")
    rows = parameter_rows(info)
    print("\nparameters:" if rows else "\nparameters: none")
    if rows:
        print(format_table(("name", "type", "default", "bounds", "description"), rows))
    return 0


def _doctor(args: argparse.Namespace) -> int:
    from ..registry import get_registry

    registry = get_registry()
    conflicts = registry.conflicts()
    report = {
        "plugins": len(registry.all()),
        "broken": [{"entry_point": b.entry_point, "distribution": b.distribution, "version": b.version,
                    "error": b.error} for b in registry.broken],
        "conflicts": [{"kind": k, "name": n, "candidates": [i.qualified_name for i in infos],
                       "bare_name_means": getattr(registry.bare_owner(k, n), "qualified_name", None)}
                      for (k, n), infos in conflicts.items()],
        "disabled": [i.qualified_name for i in registry.disabled],
        "disabled_entry_points": [f"{e.distribution}:{e.entry_point}" for e in registry.disabled_entry_points],
    }
    if args.json:
        print_json(report)
    else:
        print(f"{report['plugins']} plugin(s) usable")
        for b in registry.broken:
            print(f"BROKEN    {b}")
        for (kind, name), infos in conflicts.items():
            owner = registry.bare_owner(kind, name)
            if owner is None:
                print(f"CONFLICT  {kind} {name!r} registered by {' and '.join(i.qualified_name for i in infos)}; "
                      f"recipes must use a qualified name")
            else:
                shadowed = [i.qualified_name for i in infos if i is not owner]
                print(f"SHADOWED  {kind} {name!r} of {', '.join(shadowed)}: the bare name means the built-in "
                      f"{owner.qualified_name}; recipes must name the other one qualified (warning)")
        for info in registry.disabled:
            print(f"DISABLED  {info.kind} {info.qualified_name} (by {DISABLE_ENV} or --disable-plugin)")
        for failed in registry.disabled_entry_points:
            print(f"DISABLED  entry point {failed} (by {DISABLE_ENV} or --disable-plugin: not counted as broken)")
        if not (registry.broken or conflicts or registry.disabled or registry.disabled_entry_points):
            print("no problems found")
    return 1 if registry.broken or registry.unresolved_conflicts() else 0


def _new(args: argparse.Namespace) -> int:
    from ..scaffold import write_skeleton  # only this command needs the templates

    out = args.out or Path("pyfu-" + args.name.replace("_", "-"))
    for path in write_skeleton(args.kind, args.name, out):
        print(f"wrote {path}")
    # The environment this pyfu runs in: a bare `pip` may be another Python's.
    scripts = Path(sys.prefix) / ("Scripts" if os.name == "nt" else "bin")
    folder = _shell_path(out)
    print(f"next: {_shell_path(scripts / 'pip')} install -e {folder} && {_shell_path(scripts / 'pyfu')} check-plugin "
          f"{args.name}\n      (or activate the environment first, e.g. `source {_shell_path(scripts / 'activate')}`, "
          f"then: pip install -e {folder} && pyfu check-plugin {args.name})")
    return 0


def _shell_path(path: Path) -> str:
    """``path`` relative to the working directory when it lies below it (shorter to type), quoted for a shell."""
    import shlex

    try:
        path = path.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        pass
    return shlex.quote(str(path))
