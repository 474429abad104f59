"""What the ``pyfu`` command costs before it does anything: ``--help`` and argument errors finish
without importing torch; ``--disable-plugin`` is accepted before and after the subcommand."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from pyfu_registry.cli.main import main

#: Runs ``main(argv)`` in a fresh interpreter and prints the exit status and the heavy modules it loaded.
PROBE = """
import json, sys
from pyfu_registry.cli.main import main
try:
    code = main(sys.argv[1:])
except SystemExit as exit_:
    code = exit_.code
heavy = sorted({m.split(".")[0] for m in sys.modules} & {"torch", "torchvision", "timm", "matplotlib", "cv2", "pluggy"})
print(json.dumps({"code": code, "heavy": heavy}), file=sys.__stdout__)
"""


def probe(*argv: str) -> dict:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    done = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True, env=env, timeout=120)
    return {**json.loads(done.stdout.strip().splitlines()[-1]), "stderr": done.stderr}


@pytest.mark.parametrize("argv", [
    ("--help",), ("train", "--help"), ("plugins", "list", "--help"), ("demo", "--help"), ("export", "--help"),
    ("train",),                                   # a missing argument
    ("plugins", "list", "--kind", "nope"),        # a bad choice
    ("eval", "r.yaml", "--checkpoint", "c", "--split", "nope"),
    ("no-such-command",),
    (),                                           # no command: the help, exit 2
])
def test_help_and_argument_errors_do_not_import_torch(argv):
    result = probe(*argv)
    assert result["heavy"] == [], (argv, result)
    assert result["code"] == (0 if "--help" in argv else 2), (argv, result)


def test_a_command_that_needs_the_registry_still_loads_it():
    result = probe("plugins", "list", "--json")
    assert result["code"] == 0 and "pluggy" in result["heavy"]


def test_disable_plugin_is_accepted_after_the_subcommand_too(capsys, monkeypatch):
    # main() writes the names into the environment: setenv records the variable, so the teardown restores it.
    monkeypatch.setenv("PYFU_DISABLE_PLUGINS", "")
    before = main(["--disable-plugin", "irb", "plugins", "list", "--disable-plugin", "brb_bb", "--json"])
    assert before == 0
    report = json.loads(capsys.readouterr().out)
    names = {p["name"] for p in report["plugins"]}
    assert "irb" not in names and "brb_bb" not in names and "small_rv" in names
    assert report["disabled"] == 2
    monkeypatch.setenv("PYFU_DISABLE_PLUGINS", "")
    assert main(["plugins", "show", "irb", "--disable-plugin", "irb"]) == 2
    assert "disabled" in capsys.readouterr().err
