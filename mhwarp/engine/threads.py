"""Several CPU threads for one simulation, with the bits of one.

Warp runs a CPU launch on one thread, and a launch releases the GIL while its kernel runs
(a ctypes call), so launches over disjoint index ranges, issued from a pool of Python
threads, run in parallel. ``Threads`` splits each launch of the step this way and keeps
what one thread gives, bit for bit:

- **No kernel depends on the order of its threads.** Every kernel run over ranges writes
  only its own disks' (or cells') entries; the CPU's half-pair force gather, which hands
  reactions to higher disks in index order, is split in three launches with the same bits
  (kernels/forces.py, ``stage``); the wall forces are summed in disk order by one thread
  from the ranges' lists of wall contacts (reduce.py's listed sum); the binning of disks
  into cells, whose ``atomic_add`` Warp's CPU runs as a plain read-modify-write, runs on one
  thread (the neighbour rows are sorted, so they do not depend on the order of the cells
  anyway).
- **Status flags without races.** A kernel that records a largest or smallest value in the
  status array (``atomic_max``/``atomic_min``: a row overflow, a deep overlap, the first
  non-finite state) writes, in each range, a private copy of the status, merged (largest,
  smallest) after the launch, over the ranges up to the first that
  overflowed (one thread stops there): the values of one thread's run, so the rows grow
  to the same capacity.
- **Reductions in a fixed order.** The wall sums run in disk order on one thread whatever
  the thread count; the energies and the unbalanced force are summed on the host
  (mhwarp.engine.observe), which threads do not touch.

A run of steps (a chunk) is recorded once and replayed (``Solver`` drops a recording
exactly when it would drop a graph), one of these ways, all with the same bits, chosen per chunk
(``may_spin``):

- **Graphs that spin.** One Warp CPU graph a thread, captured from the same launches: the
  thread's range of each (a launch on one thread: on the first), then a barrier
  (kernels/sync.py); a reporting launch's private statuses are merged by a kernel on the
  first thread behind a barrier; the rebuild is the graph's conditional branch, entered
  behind a barrier so that every thread has tested the flag before the rebuild clears it.
  The threads replay their graphs at once, a step without Python. Used only where every
  thread has a core to itself now (a spinning thread holds its core).
- **One thread's graph.** Where a core for each thread is not to be had now, the chunk is
  captured as one graph on the calling thread, each launch over one range (the split
  gather's one-range form has the one-pass kernel's bits): one thread's speed, not the
  milliseconds a spinning barrier waits for a descheduled partner.
- **Launch by launch** (mode "lock", which the tests use). The launches as a list (the
  rebuild a branch the host decides from the rebuild flag), run one at a time from the
  pool, woken through locks, the host merging the private statuses.
"""

from __future__ import annotations

import functools
import os
import platform
import threading

import numpy as np
import warp as wp

from ..kernels import sync
from ..kernels import (STATUS_BAD_INDEX, STATUS_BAD_STEP, STATUS_CELL_MAX, STATUS_DEEP_OVERLAP, STATUS_MAX_COUNT,
                       STATUS_OVERFLOW, STATUS_SIZE)

# status entries that kernels raise (overflow flag, largest counts) or lower (first bad
# step and disk, deepest overlap's disk) with atomics
RAISED = [STATUS_OVERFLOW, STATUS_MAX_COUNT, STATUS_CELL_MAX]
LOWERED = [STATUS_BAD_STEP, STATUS_BAD_INDEX, STATUS_DEEP_OVERLAP]

_pools: dict[int, "Workers"] = {}
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_pools.clear)

# spinning barriers inside captured graphs need a store order that x86-64 gives (kernels/sync.py)
SPIN = platform.machine().lower() in ("x86_64", "amd64")
SINGLE = "single"  # (what _capturing holds while one thread's graph of a whole chunk is captured)


class Workers:
    """``count`` daemon threads, each handed one call at a time through a pair of locks: a
    lock's release wakes its waiter in about 13 us here, against some 140 us for a
    ThreadPoolExecutor's queue and futures (measured on this 2-core machine)."""

    def __init__(self, count: int):
        self._go = [threading.Lock() for _ in range(count)]
        self._done = [threading.Lock() for _ in range(count)]
        self._calls = [None] * count
        self._errors = [None] * count
        for k in range(count):
            self._go[k].acquire()
            self._done[k].acquire()
            threading.Thread(target=self._serve, args=(k,), name=f"mhwarp-cpu-{k + 1}", daemon=True).start()
        self._lock = threading.Lock()  # one caller at a time

    def _serve(self, k):
        while True:
            self._go[k].acquire()
            try:
                self._calls[k]()
            except BaseException as error:  # handed to the caller
                self._errors[k] = error
            self._done[k].release()

    def run(self, calls):
        """Run calls[0] here and calls[1:] on the workers; return when all are done, even
        when interrupted (Ctrl-C): every worker started is waited for, then the first
        error or interrupt is raised, so no worker is left running behind the caller."""
        with self._lock:
            started, pending = 0, None
            try:
                for k in range(len(calls) - 1):
                    self._calls[k], self._errors[k] = calls[k + 1], None
                    self._go[k].release()
                    started += 1
                calls[0]()
            except BaseException as error:
                pending = error
            for k in range(started):
                while True:
                    try:
                        self._done[k].acquire()
                        break
                    except BaseException as error:  # an interrupt while waiting: wait on
                        pending = pending or error
            if pending is not None:
                raise pending
            for k in range(started):
                if self._errors[k] is not None:
                    raise self._errors[k]


def available_cores() -> int:
    """The cores this process may run on (its CPU affinity)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # (not on every platform)
        return os.cpu_count() or 1


def resolve_threads(threads, device) -> int:
    """The CPU threads a simulation on ``device`` uses: ``threads`` (1 or more), 0 for the
    cores this process may use, None (the default) for one: on this project's 2-core CPU two
    threads step a specimen 0.83-1.28 times as fast as one (docs/performance.md), slower
    below some thousands of disks, so they are asked for, not assumed. 1 on a GPU, where
    threads do not apply."""
    if threads is None:
        count = 1
    elif isinstance(threads, (int, np.integer)) and not isinstance(threads, bool) and threads == 0:
        count = available_cores()
    elif isinstance(threads, (int, np.integer)) and not isinstance(threads, bool) and threads >= 1:
        count = int(threads)
    else:
        raise ValueError(f"threads = {threads!r}: use a whole number >= 1, 0 for the cores this process may use "
                         f"({available_cores()}), or None for one")
    return 1 if device.is_cuda else count


def _pool(workers: int) -> Workers:
    """One pool of ``workers`` threads per count, shared by the simulations of a process (a
    forked child, which inherits none of the threads, makes its own)."""
    pool = _pools.get(workers)
    if pool is None:
        pool = _pools[workers] = Workers(workers)
    return pool


def split(length: int, parts: int):
    """``length`` indices as at most ``parts`` contiguous ranges (start, stop), none empty,
    the first ones one longer where it does not divide."""
    parts = max(1, min(parts, length))
    size, extra = divmod(length, parts)
    ranges, start = [], 0
    for k in range(parts):
        stop = start + size + (k < extra)
        ranges.append((start, stop))
        start = stop
    return ranges


def running_elsewhere() -> int:
    """Tasks of the machine running now besides the calling thread (/proc/loadavg; 0 where
    it cannot be read)."""
    try:
        with open("/proc/loadavg") as f:
            return max(0, int(f.read().split()[3].split("/")[0]) - 1)
    except (OSError, ValueError, IndexError):
        return 0


def barrier_mode() -> str:
    """MHWARP_THREAD_BARRIERS: "auto" (default: spin while every thread has a core to
    itself, else one thread's graph), "spin" (always, on x86-64: a machine or a share of it
    held for this run alone), "single" (one thread's graph always) or "lock" (launch by
    launch from the lock-woken pool)."""
    mode = os.environ.get("MHWARP_THREAD_BARRIERS", "auto").strip().lower() or "auto"
    if mode not in ("auto", "spin", "lock", "single"):
        raise ValueError(f"MHWARP_THREAD_BARRIERS = {mode!r}: use auto, spin, lock or single")
    return mode


class Recorded:
    """A run of launches to replay: its body, and the forms made of it so far."""

    def __init__(self, body):
        self.body, self.graphs, self.program, self.single = body, None, None, None


class Threads:
    """Launches on ``count`` CPU threads (this one and ``count - 1`` pool workers) against
    the status array ``status``."""

    def __init__(self, device, count: int, status):
        if not device.is_cpu or count < 2:
            raise ValueError("Threads: a CPU and 2 threads or more")
        self.device, self.count, self.status = device, int(count), status
        self.private = wp.zeros(self.count * STATUS_SIZE, dtype=wp.int32, device=device)
        self._private_views = [self.private[k * STATUS_SIZE:(k + 1) * STATUS_SIZE] for k in range(self.count)]
        self._private_host = self.private.numpy().reshape(self.count, STATUS_SIZE)  # (the same memory)
        self._recording = None
        self._capturing = None  # the thread whose graph is being captured
        # how replays run: "auto", or "spin" / "lock" always (MHWARP_THREAD_BARRIERS; tests set it)
        self.mode = barrier_mode()
        self.spun = self.locked = self.singled = 0  # replays run each way
        self.arrivals = wp.zeros(self.count * sync.SLOT, dtype=wp.int64, device=device)
        self.spins = wp.zeros(self.count * sync.SLOT, dtype=wp.int64, device=device)
        self.abort = wp.zeros(1, dtype=wp.int64, device=device)  # set when a thread's replay failed

    @property
    def pool(self) -> Workers:
        return _pool(self.count - 1)

    # -- launches ---------------------------------------------------------------------------
    def launch(self, kernel, dim, inputs, ranged=False, reports=False, bounded=False):
        """``kernel`` over ``dim``; ``ranged``: over contiguous ranges on the threads (the
        kernel takes the range's first index as its last input; ``bounded``: its first and
        its end as the last two); ``reports``: its status (the first input) takes
        largest/smallest values with atomics, so each range writes a private copy."""
        ranged = ranged or bounded
        if self._capturing is not None:
            self._capture_launch(kernel, dim, inputs, ranged, reports, bounded)
            return
        if ranged and isinstance(dim, int) and dim > 1:
            ranges = split(dim, self.count)
            private = reports and len(ranges) > 1
            commands = [wp.launch(kernel, dim=stop - start, device=self.device, record_cmd=True,
                                  inputs=[self._private_views[k] if private else inputs[0]] + list(inputs[1:])
                                  + ([start, stop] if bounded else [start]))
                        for k, (start, stop) in enumerate(ranges)]
            operation = ("launch", commands, private, inputs[0])
        else:
            extra = ([0, dim] if bounded else [0]) if ranged else []
            commands = [wp.launch(kernel, dim=dim, device=self.device, record_cmd=True,
                                  inputs=list(inputs) + extra)]
            operation = ("launch", commands, False, inputs[0])
        if self._recording is not None:
            self._recording.append(operation)
        else:
            self._run(operation)

    def branch(self, flag, body):
        """The launches of ``body()``, run when ``flag[0]`` is non-zero at that point."""
        if self._capturing is SINGLE:
            wp.capture_if(flag, on_true=body)
            return
        if self._capturing is not None:
            def body_after_all_tested():
                self._barrier()  # every thread has read the flag before the body may clear it
                body()
            wp.capture_if(flag, on_true=body_after_all_tested)
            return
        if self._recording is None:
            if flag.numpy()[0] != 0:
                body()
            return
        outer, self._recording = self._recording, []
        try:
            body()
            self._recording, inner = outer, self._recording
        except BaseException:
            self._recording = outer
            raise
        self._recording.append(("branch", flag.numpy(), inner))

    def record(self, body):
        """The launches of ``body()``, for ``replay`` (captured or listed when first needed:
        the Solver drops a recording whenever what its launches read would change)."""
        if self._recording is not None or self._capturing is not None:
            raise RuntimeError("a recording is already under way")
        return Recorded(body)

    def replay(self, recorded):
        """Run a recording: as one captured graph a thread, the threads meeting at spinning
        barriers, when every thread has a core to itself now (``may_spin``); else as one
        graph on this thread alone (the launches over one range each). Mode "lock" (tests):
        launch by launch, the threads woken through locks. All give the same bits."""
        if self.mode == "single" or (self.mode in ("auto", "spin") and not self.may_spin()):
            # a core for each thread is not to be had now: the chunk as one thread's graph
            if recorded.single is None:
                recorded.single = self._capture_single(recorded.body)
            self.singled += 1
            wp.capture_launch(recorded.single)
            return
        if self.mode != "lock":
            if recorded.graphs is None:
                recorded.graphs = self._capture_graphs(recorded.body)
            self.spun += 1
            try:
                self.pool.run([functools.partial(self._replay_graph, graph) for graph in recorded.graphs])
            except BaseException:
                if self.abort.numpy()[0]:  # a replay failed: the threads have left their barriers
                    self.abort.zero_()
                    self.arrivals.zero_()
                    recorded.graphs = None
                raise
            return
        if recorded.program is None:
            self._recording = []
            try:
                recorded.body()
                recorded.program = self._recording
            finally:
                self._recording = None
        self.locked += 1
        pending = None
        for operation in recorded.program:  # an interrupt waits for the chunk's end, as in a graph
            try:
                self._run(operation)
            except KeyboardInterrupt as error:
                pending = error
        if pending is not None:
            raise pending

    def _capture_single(self, body):
        """The chunk as one graph run by the calling thread: each launch over one range (the
        split gather's one-range form, with the bits of the one-pass kernel)."""
        return self._capture(body, SINGLE)

    def _capture(self, body, who):
        """``body``'s launches captured as ``who``'s graph (a thread index, or SINGLE)."""
        self._capturing = who
        try:
            with wp.ScopedCapture(device=self.device, force_module_load=True) as capture:
                body()
        finally:
            self._capturing = None
        return capture.graph

    def may_spin(self):
        """Spinning threads need a core each: a spinning thread whose partner waits for a
        core holds its own until the scheduler's slice ends (milliseconds a barrier). So
        spin only on x86-64 (kernels/sync.py), within this process's cores, and while the
        tasks running now besides this thread leave a core to each of ours."""
        if self.mode != "auto":
            return self.mode == "spin" and SPIN
        if not SPIN or self.count > available_cores():
            return False
        return running_elsewhere() + self.count <= available_cores()

    def _capture_graphs(self, body):
        return [self._capture(body, k) for k in range(self.count)]

    # -- captured graphs, one a thread ------------------------------------------------------
    def _replay_graph(self, graph):
        """One thread's graph; if it fails, the others are let out of their barriers (they
        would spin for ever) and the state is left as it is, an error raised."""
        try:
            wp.capture_launch(graph)
        except BaseException:
            self.abort.fill_(1)
            raise

    def _barrier(self):
        wp.launch(sync.spin_barrier, dim=1, device=self.device,
                  inputs=[self.arrivals, self.spins, self.abort, self._capturing, self.count])

    def _capture_launch(self, kernel, dim, inputs, ranged, reports, bounded):
        """Thread ``_capturing``'s part of a launch, then the barrier: its range of a ranged
        launch (a private status where the kernel reports, merged by thread 0 after all are
        done), or the whole launch on thread 0."""
        k = self._capturing
        if k is SINGLE:
            extra = ([0, dim] if bounded else [0]) if ranged else []
            wp.launch(kernel, dim=dim, device=self.device, inputs=list(inputs) + extra)
            return
        if ranged and isinstance(dim, int) and dim > 1:
            ranges = split(dim, self.count)
            private = reports and len(ranges) > 1
            if k < len(ranges):
                start, stop = ranges[k]
                status = inputs[0]
                if private:
                    status = self._private_views[k]
                    wp.launch(sync.copy_status, dim=STATUS_SIZE, inputs=[inputs[0], status], device=self.device)
                wp.launch(kernel, dim=stop - start, device=self.device,
                          inputs=[status] + list(inputs[1:]) + ([start, stop] if bounded else [start]))
            self._barrier()
            if private:
                if k == 0:
                    wp.launch(sync.merge_status, dim=1, inputs=[inputs[0], self.private, len(ranges)],
                              device=self.device)
                self._barrier()
            return
        if k == 0:
            extra = ([0, dim] if bounded else [0]) if ranged else []
            wp.launch(kernel, dim=dim, device=self.device, inputs=list(inputs) + extra)
        self._barrier()

    def _run(self, operation):
        kind = operation[0]
        if kind == "branch":
            _, flag, inner = operation
            if flag[0] != 0:
                for inner_operation in inner:
                    self._run(inner_operation)
            return
        _, commands, private, status = operation
        if private:
            main = status.numpy()
            used = self._private_host[:len(commands)]
            used[:] = main
        try:
            if len(commands) == 1:
                commands[0].launch()
            else:
                self.pool.run([command.launch for command in commands])
        finally:
            if private:
                self._merge(used, main)

    @staticmethod
    def _merge(used, main):
        """The ranges' private statuses ``used`` into ``main``: one thread stops at the first
        disk that overflows (every later one returns at once), so the ranges after the first
        that overflowed do not count (kernels/sync.py, merge_status, does the same)."""
        overflowed = np.flatnonzero(used[:, STATUS_OVERFLOW])
        if overflowed.size:
            used = used[:overflowed[0] + 1]
        main[RAISED] = used[:, RAISED].max(axis=0)
        main[LOWERED] = used[:, LOWERED].min(axis=0)
