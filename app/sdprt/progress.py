"""Progress for long work: a bar on stderr that appears only once the work has taken a second."""

from __future__ import annotations

import sys
import threading
import time
from contextlib import contextmanager


@contextmanager
def progress_bar(description: str, total: int, enabled: bool = True, delay: float = 1.0):
    """Yields update(done) -> None. The bar (rich, with ETA) starts after `delay` seconds."""
    if not enabled or not sys.stderr:
        yield lambda done: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    start = time.perf_counter()
    state = {"bar": None, "task": None}
    console = Console(file=sys.stderr)

    def update(done: int) -> None:
        if state["bar"] is None:
            if time.perf_counter() - start < delay:
                return
            bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                           TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=console,
                           transient=False)
            bar.start()
            state["bar"], state["task"] = bar, bar.add_task(description, total=total)
        state["bar"].update(state["task"], completed=done)

    completed = False
    try:
        yield update
        completed = True
    finally:
        if state["bar"] is not None:
            if completed:  # an interrupted bar stays where the work stopped
                state["bar"].update(state["task"], completed=total)
            state["bar"].stop()


def run_polled(work, poll, update, cancel, interval: float = 0.1):
    """Runs work() (native code that releases the GIL) on a worker thread while this thread calls
    update(poll()) every `interval` seconds: one call for the whole job, so no thread waits at the
    seams between chunks, and still a live bar. Ctrl-C (or any error here) calls cancel() and waits
    until the worker has stopped (a second Ctrl-C does not cut that wait short), then re-raises.
    Returns work()'s result; its exception is raised here.

    Completion is an Event the worker sets, not Thread.join/is_alive: a join interrupted by a real
    SIGINT can leave the thread marked as stopped while it still runs (CPython 3.11), and a process
    that exits with the worker inside OpenMP code aborts."""
    import threading

    out: dict = {}
    done = threading.Event()

    def target():
        try:
            out["value"] = work()
        except BaseException as e:  # handed to the caller's thread
            out["error"] = e
        finally:
            done.set()

    t = threading.Thread(target=target, name="sdprt-work", daemon=True)
    t.start()
    try:
        while not done.wait(interval):
            update(poll())
        update(poll())
    except BaseException:  # Ctrl-C, or the bar failing: the worker stops too
        cancel()
        while not done.is_set():
            try:
                done.wait()
            except KeyboardInterrupt:
                pass
        raise
    if "error" in out:
        raise out["error"]
    return out["value"]


class Cancel:
    """Stops a bake from another thread (the viewer's window closing while it bakes). The sweeps a
    thread runs inside `cancellable(token)` register with the token while they run; cancel()
    cancels them (Sweep.cancel: run() skips the nodes it has not begun and raises "cancelled"),
    and every sweep that starts afterwards under the token is cancelled before it begins."""

    def __init__(self):
        self._lock = threading.Lock()
        self._running: list = []
        self.cancelled = False
        self.stopped: list = []  # the sweeps that were running or began after cancel()

    @property
    def running_sweeps(self) -> int:
        """How many sweeps under this token run now."""
        with self._lock:
            return len(self._running)

    def cancel(self) -> None:
        with self._lock:
            self.cancelled = True
            for sweep in self._running:
                sweep.cancel()

    @contextmanager
    def running(self, sweep):
        with self._lock:
            if self.cancelled:
                sweep.cancel()
            self._running.append(sweep)
        try:
            yield
        finally:
            with self._lock:
                self._running.remove(sweep)
                if self.cancelled:
                    self.stopped.append(sweep)


_local = threading.local()


@contextmanager
def cancellable(token: Cancel):
    """The sweeps this thread runs inside the block can be stopped by token.cancel()."""
    prev = getattr(_local, "token", None)
    _local.token = token
    try:
        yield token
    finally:
        _local.token = prev


@contextmanager
def sweep_running(sweep):
    """Where a sweep runs (visibility.trace_sweep, dynamic scenes): registers it with this
    thread's Cancel token, if it has one."""
    token = getattr(_local, "token", None)
    if token is None:
        yield
        return
    with token.running(sweep):
        yield
