"""Thread defaults: OpenMP told to wait passively before torch loads, the thread count from the
CPUs this process may use (affinity, cgroup quota, local ranks), the choice printed once."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from pyfu_registry import threads

REPO = Path(__file__).resolve().parent.parent

#: Runs the pyfu command in-process and prints OMP_WAIT_POLICY as it was when torch was first imported.
WATCH_TORCH_IMPORT = """
import os, sys
seen = []
class Watch:
    def find_spec(self, name, path=None, target=None):
        if name == "torch" and not seen:
            seen.append(os.environ.get("OMP_WAIT_POLICY", "unset"))
        return None
sys.meta_path.insert(0, Watch())
from pyfu_registry.cli.main import main
code = main(["graph", sys.argv[1]])
print("policy-at-torch-import:", seen[0] if seen else "torch not imported", "exit:", code)
"""


def _run(code: str, *args: str, **env: str) -> subprocess.CompletedProcess:
    environ = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "OMP_NUM_THREADS")}
    return subprocess.run([sys.executable, "-c", code, *args], env={**environ, **env}, capture_output=True,
                          text=True, timeout=120)


@pytest.mark.parametrize("users, policy", [(None, "PASSIVE"), ("ACTIVE", "ACTIVE")], ids=["unset", "users"])
def test_pyfu_sets_passive_before_torch_loads_and_keeps_the_users_choice(users, policy):
    recipe = str(REPO / "recipes" / "demo_cpu.yaml")
    done = _run(WATCH_TORCH_IMPORT, recipe, **({"OMP_WAIT_POLICY": users} if users else {}))
    assert f"policy-at-torch-import: {policy} exit: 0" in done.stdout, done.stderr


def test_prefer_passive_only_when_unset():
    environ: dict[str, str] = {}
    assert threads.prefer_passive_openmp(environ) is True and environ == {"OMP_WAIT_POLICY": "PASSIVE"}
    environ = {"OMP_WAIT_POLICY": "active"}
    assert threads.prefer_passive_openmp(environ) is False and environ == {"OMP_WAIT_POLICY": "active"}


def test_cgroup_quota_rounds_up_and_max_means_none(tmp_path):
    cpu_max = tmp_path / "cpu.max"
    for text, want in (("max 100000\n", None), ("150000 100000\n", 2), ("50000 100000", 1), ("400000 100000", 4),
                       ("garbage", None), ("", None)):
        cpu_max.write_text(text)
        assert threads.cgroup_cpu_limit(cpu_max) == want, text
    assert threads.cgroup_cpu_limit(tmp_path / "absent") is None


def test_default_threads_follow_affinity_and_share_among_local_ranks():
    cpus = threads.available_cpus()
    assert 1 <= cpus <= len(os.sched_getaffinity(0))
    assert threads.default_threads({}) == cpus
    assert threads.default_threads({"LOCAL_WORLD_SIZE": "2"}) == max(1, cpus // 2)
    assert threads.default_threads({"LOCAL_WORLD_SIZE": str(4 * cpus)}) == 1
    assert threads.default_threads({"LOCAL_WORLD_SIZE": "x"}) == cpus


@pytest.mark.slow
def test_the_choice_is_applied_and_printed_once():
    code = ("import torch\nfrom pyfu_registry.threads import apply_thread_default as a\n"
            "print(a(None), torch.get_num_threads())\nprint(a(1), torch.get_num_threads())\n")
    done = _run(code)
    cpus = threads.available_cpus()
    assert done.stdout.split() == [str(cpus), str(cpus), "1", "1"], done.stderr
    lines = [line for line in done.stderr.splitlines() if "torch threads" in line]
    assert lines == [f"pyfu: torch threads: {cpus} ({cpus} CPUs this process may use); OpenMP wait policy: "
                     "OpenMP's default"]
    done = _run(code, OMP_NUM_THREADS="1", OMP_WAIT_POLICY="PASSIVE")
    assert done.stdout.split() == ["1", "1", "1", "1"], done.stderr
    assert "torch threads: 1 (OMP_NUM_THREADS); OpenMP wait policy: PASSIVE" in done.stderr
