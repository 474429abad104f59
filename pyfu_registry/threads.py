"""CPU thread defaults that stay sane on a busy machine.

torch's OpenMP threads spin while they wait for work by default; on cores that other jobs
hold, a spinning thread burns the time slice its siblings need, and a small step takes tens of
times longer. :func:`prefer_passive_openmp` asks OpenMP to sleep instead (it must run before
torch is first imported: OpenMP reads the variable once, when it loads), and
:func:`apply_thread_default` sets torch's thread count from the CPUs this process may use.
"""

from __future__ import annotations

import math
import os
import sys
from collections.abc import MutableMapping
from pathlib import Path

#: What :func:`prefer_passive_openmp` sets when the user did not set ``OMP_WAIT_POLICY``.
PASSIVE = "PASSIVE"

_logged = False


def prefer_passive_openmp(environ: MutableMapping[str, str] = os.environ) -> bool:
    """Set ``OMP_WAIT_POLICY=PASSIVE`` unless the user set it; True when it was set here.

    Called first thing by the ``pyfu`` command, before anything imports torch; child processes
    (data-loader workers, torchrun's ranks) inherit it."""
    if "OMP_WAIT_POLICY" in environ:
        return False
    environ["OMP_WAIT_POLICY"] = PASSIVE
    return True


def cgroup_cpu_limit(cpu_max: Path = Path("/sys/fs/cgroup/cpu.max")) -> int | None:
    """The CPUs a cgroup v2 quota allows (``cpu.max`` = ``QUOTA PERIOD``, rounded up), None without one."""
    try:
        quota, period = cpu_max.read_text().split()[:2]
    except (OSError, ValueError):
        return None
    if quota == "max":
        return None
    try:
        return max(1, math.ceil(int(quota) / int(period)))
    except (ValueError, ZeroDivisionError):
        return None


def available_cpus() -> int:
    """CPUs this process may run on: its affinity mask (``os.sched_getaffinity``), capped by a
    cgroup CPU quota (containers), at least 1."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not Linux
        cpus = os.cpu_count() or 1
    limit = cgroup_cpu_limit()
    return max(1, min(cpus, limit) if limit else cpus)


def default_threads(environ: MutableMapping[str, str] = os.environ) -> int:
    """torch's intra-op threads when the recipe names none: the CPUs this process may use,
    shared among the local ranks under torchrun (``LOCAL_WORLD_SIZE``)."""
    try:
        local_ranks = max(1, int(environ.get("LOCAL_WORLD_SIZE", "1")))
    except ValueError:
        local_ranks = 1
    return max(1, available_cpus() // local_ranks)


def apply_thread_default(requested: int | None, *, log: bool = True) -> int:
    """Set torch's thread count: ``requested`` (``train.threads``), else ``OMP_NUM_THREADS`` when
    the user set it, else :func:`default_threads`; the choice is printed once per process."""
    import torch

    global _logged
    if requested:
        threads, why = requested, "train.threads"
    elif os.environ.get("OMP_NUM_THREADS", "").strip().isdigit():
        threads, why = int(os.environ["OMP_NUM_THREADS"]), "OMP_NUM_THREADS"
    else:
        threads, why = default_threads(), f"{available_cpus()} CPUs this process may use"
    threads = max(1, threads)
    if torch.get_num_threads() != threads:
        torch.set_num_threads(threads)
    if log and not _logged:
        _logged = True
        wait = os.environ.get("OMP_WAIT_POLICY", "OpenMP's default")
        print(f"pyfu: torch threads: {threads} ({why}); OpenMP wait policy: {wait}", file=sys.stderr)
    return threads
