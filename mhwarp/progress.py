"""Progress lines of a long run: the time elapsed and an estimate of the time left (ETA),
from the rate of the work done so far in this process (a resumed run counts from its
resume, so that the time a checkpoint saved does not shorten the estimate)."""

from __future__ import annotations

import os
import sys
import tempfile
import time


def duration(seconds):
    """``seconds`` [s] as '45 s', '12 min 05 s' or '3 h 07 min'."""
    seconds = max(0.0, float(seconds))
    if seconds < 60:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{int(seconds // 60)} min {int(seconds % 60):02d} s"
    return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60):02d} min"


class Progress:
    """Work from ``done`` (at construction) to ``total`` (steps, say), timed by ``clock``
    (seconds). ``line(done)``: 'elapsed 2 min 10 s, ETA 8 min 40 s' at ``done``."""

    def __init__(self, total, done=0, clock=time.perf_counter):
        self.total, self.first, self.clock = total, done, clock
        self.started = clock()

    def elapsed(self):
        return self.clock() - self.started

    def remaining(self, done):
        """Seconds left at ``done``, at the rate since the start; None before any work."""
        work = done - self.first
        if work <= 0:
            return None
        return max(0.0, self.total - done) * self.elapsed() / work

    def line(self, done):
        left = self.remaining(done)
        eta = "ETA unknown" if left is None else f"ETA {duration(left)}"
        return f"elapsed {duration(self.elapsed())}, {eta}"


CUDA_DRIVER_LINE = "Could not find or load the NVIDIA CUDA driver"


def without_cuda_driver_line(function):
    """``function()`` (warp.init) with the standard error of the process caught (Warp's
    native code writes to file descriptor 2), then written on without the line that
    says no CUDA driver was found: noise for a run on the CPU."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as caught:
        os.dup2(caught.fileno(), 2)
        try:
            return function()
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            caught.seek(0)
            for line in caught.read().decode(errors="replace").splitlines(keepends=True):
                if CUDA_DRIVER_LINE not in line:
                    sys.stderr.write(line)
            sys.stderr.flush()
