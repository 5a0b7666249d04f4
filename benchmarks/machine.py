"""What else the machine was doing while a benchmark ran (it is shared: say so with the numbers).

:class:`OtherLoad` reads ``/proc/stat`` (CPU busy time of the whole machine) and this
process's own CPU time (threads and waited-for children) before and after a block; the
difference is the average number of cores that *other* processes kept busy. A multi-core
speed-up measured while another process held a core is not a property of symform.
"""
from __future__ import annotations

import os
import resource
import time


def _busy_seconds() -> float | None:
    try:
        with open("/proc/stat") as fh:
            parts = fh.readline().split()
    except OSError:
        return None
    vals = [int(v) for v in parts[1:]]
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0)
    return (sum(vals[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _own_seconds() -> float:
    s = resource.getrusage(resource.RUSAGE_SELF)
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


class OtherLoad:
    """``with OtherLoad() as load: ...``; then ``load.cores``: cores busy with other work (average)."""

    def __enter__(self):
        self.t, self.busy, self.own = time.perf_counter(), _busy_seconds(), _own_seconds()
        return self

    def __exit__(self, *exc):
        wall = time.perf_counter() - self.t
        busy = _busy_seconds()
        if busy is None or self.busy is None or wall <= 0:
            self.cores = float("nan")
        else:
            # children of process pools exit after the block: their time may be missing from
            # RUSAGE_CHILDREN, which then counts as "other"; the pool's own block says so
            self.cores = max(0.0, ((busy - self.busy) - (_own_seconds() - self.own)) / wall)
        return False


def background(seconds: float = 1.0) -> float:
    """Cores kept busy by other processes while this one sleeps for ``seconds``."""
    with OtherLoad() as load:
        time.sleep(seconds)
    return load.cores
