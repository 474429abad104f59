"""Progress of the long commands: numbered phase lines (export, graph) and a scan bar (data
overlap) on a terminal's stderr, nothing on a pipe; stdout keeps only the result."""

import fcntl
import io
import json
import os
import pty
import struct
import subprocess
import sys
import termios
from pathlib import Path

from pyfu_registry.cli.phases import Phases, interactive

REPO = Path(__file__).resolve().parent.parent


def _on_a_terminal(*argv: str) -> tuple[int, str, str]:
    """Run ``pyfu ARGV`` with stderr on a pseudo-terminal (as in a shell) and stdout on a pipe."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a terminal has a size; tqdm needs it
    proc = subprocess.Popen([sys.executable, "-m", "pyfu_registry.cli", *argv], stdout=subprocess.PIPE, stderr=slave,
                            env=dict(os.environ, OMP_NUM_THREADS="1"))
    os.close(slave)
    chunks = []
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the terminal closed with the process
            break
        if not chunk:
            break
        chunks.append(chunk)
    out = proc.stdout.read().decode()
    code = proc.wait(timeout=120)
    os.close(master)
    return code, out, b"".join(chunks).decode(errors="replace")


def test_phases_number_each_line_and_stay_off_a_pipe():
    stream = io.StringIO()
    phases = Phases("pyfu x", 2, enabled=True, stream=stream)
    phases.start("first")
    phases.start("second")
    phases.done()
    lines = stream.getvalue().splitlines()
    assert [line.split(" (")[0] for line in lines[:2]] == ["pyfu x: [1/2] first", "pyfu x: [2/2] second"]
    assert lines[0].endswith("s so far)") and lines[2].startswith("pyfu x: done in ")
    quiet = io.StringIO()
    Phases("pyfu x", 1, stream=quiet).start("first")  # a StringIO is no terminal
    assert quiet.getvalue() == "" and not interactive(quiet)


def test_graph_on_a_terminal_shows_its_phases_and_keeps_stdout_json():
    code, out, err = _on_a_terminal("graph", str(REPO / "recipes" / "demo_cpu.yaml"), "--json")
    assert code == 0, err
    assert json.loads(out)["parameters"] > 0
    assert "pyfu graph: [1/2] validate the graph" in err and "pyfu graph: [2/2] build it on the meta device" in err
    assert "pyfu graph: done in" in err


def test_data_overlap_on_a_terminal_counts_the_scans(tiny_root):
    code, out, err = _on_a_terminal("data", "overlap", "--dataset", str(tiny_root), "--sequences", "08", "--json")
    assert code == 0, err
    assert json.loads(out)["overlap"]["width"] > 0
    scans = len(list((tiny_root / "sequences" / "08" / "velodyne").glob("*.bin")))
    assert "pyfu data overlap" in err and f"0/{scans} [" in err  # tqdm's bar over the sequence's scans
