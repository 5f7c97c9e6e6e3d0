"""How much memory this process may take: the machine's, its cgroup's and its own limits."""

from __future__ import annotations

import functools
import os
from pathlib import Path

GiB = 2**30

_USED = {"RLIMIT_AS": "VmSize", "RLIMIT_DATA": "VmData"}
"""What each of the process's limits counts, as ``/proc/self/status`` names it."""


def process_headroom() -> int | None:
    """What the process's address-space and data limits leave it [bytes]; None if unlimited."""
    try:
        import resource
    except ImportError:  # pragma: no cover - not POSIX
        return None
    try:
        status = Path("/proc/self/status").read_text(encoding="ascii", errors="replace")
    except OSError:
        status = ""
    used = {}
    for line in status.splitlines():
        name, _, value = line.partition(":")
        parts = value.split()
        if name in _USED.values() and parts and parts[0].isdigit():
            used[name] = int(parts[0]) * 1024  # kB
    left = []
    for limit, counted in _USED.items():
        soft, _ = resource.getrlimit(getattr(resource, limit))
        if soft != resource.RLIM_INFINITY and soft >= 0:
            left.append(soft - used.get(counted, 0))
    return min(left) if left else None


@functools.lru_cache(maxsize=1)
def machine_memory() -> int:
    """This machine's physical memory, or its cgroup's limit if lower [bytes]; 4 GiB if unknown."""
    sizes = []
    try:
        sizes.append(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):
        pass
    try:
        text = Path("/sys/fs/cgroup/memory.max").read_text().strip()
        if text.isdigit():
            sizes.append(int(text))
    except OSError:
        pass
    sizes = [v for v in sizes if v > 0]
    return min(sizes) if sizes else 4 * GiB
