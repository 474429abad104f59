"""The ``pyfu`` command: one module per command group, each adding its sub-parsers.

Bad input raises :class:`~pyfu_registry.errors.PyfuError`; it is printed as one message
and the command exits with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Sequence

from ..errors import PyfuError
from ..kinds import DISABLE_ENV
from ..threads import prefer_passive_openmp

#: Command-group modules under ``pyfu_registry.cli``; each defines ``register(subparsers)``.
COMMAND_MODULES = (
    "plugins_cmd",
    "recipe_cmd",
    "graph_cmd",
    "check_cmd",
    "eval_labels_cmd",
    "data_cmd",
    "train_cmd",
    "eval_cmd",
    "predict_cmd",
    "demo_cmd",
    "study_cmd",
    "export_cmd",
)

EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every command group registered."""
    parser = argparse.ArgumentParser(
        prog="pyfu",
        description="PyFu registry: plugins, recipes, validation, training and evaluation "
        "of Pyramid Fusion Networks for camera+lidar 3D semantic segmentation.",
    )
    parser.add_argument("--disable-plugin", action="append", default=[], metavar="NAME", help=DISABLE_HELP)
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in COMMAND_MODULES:
        importlib.import_module(f"{__package__}.{module_name}").register(subparsers)
    for command in _commands(parser):
        # Also after the subcommand (`pyfu plugins list --disable-plugin X`); its own dest, so that the
        # subcommand's default cannot overwrite names given before it.
        command.add_argument("--disable-plugin", dest="disable_plugin_after", action="append",
                             default=argparse.SUPPRESS, metavar="NAME", help=DISABLE_HELP)
    return parser


DISABLE_HELP = "disable a plugin by name or dist:name (repeatable; also PYFU_DISABLE_PLUGINS)"


def _commands(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """The parsers that run a command (the leaves of the sub-command tree)."""
    groups = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]  # noqa: SLF001
    if not groups:
        return [parser]
    return [leaf for group in groups for sub in dict.fromkeys(group.choices.values()) for leaf in _commands(sub)]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    prefer_passive_openmp()  # before anything imports torch: OpenMP reads it once, when it loads
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_BAD_INPUT
    disabled = [*args.disable_plugin, *getattr(args, "disable_plugin_after", [])]
    if disabled:
        current = [n for n in os.environ.get(DISABLE_ENV, "").split(",") if n]
        os.environ[DISABLE_ENV] = ",".join(current + disabled)
    from ..outputs import Terminated, install_sigterm

    install_sigterm()  # SIGTERM unwinds like Ctrl-C: no temporary file is left behind
    try:
        return int(args.func(args) or 0)
    except PyfuError as error:
        print(f"pyfu: error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # output piped into head & co.: not an error
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the interpreter's flush at exit
        return 0
    except Terminated:
        print("pyfu: terminated (SIGTERM); files being written were removed, finished ones kept", file=sys.stderr)
        return _exiting(argv, 143)
    except KeyboardInterrupt:
        print("pyfu: interrupted", file=sys.stderr)
        return _exiting(argv, 130)


def _exiting(argv: Sequence[str] | None, status: int) -> int:
    """The command line's process stops after an interrupt: everything of ours was unwound (files
    being written removed, locks released), so it exits now, ignoring further signals and skipping
    the interpreter's tear-down of a half-run step (torch's exit hooks can abort or print a traceback
    there). Called with arguments from Python (tests, embedding), it just returns ``status``."""
    if argv is not None:
        return status
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    from ..outputs import remove_temporaries

    remove_temporaries()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass
    os._exit(status)


if __name__ == "__main__":
    sys.exit(main())
