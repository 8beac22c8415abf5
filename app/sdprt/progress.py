"""Progress for long work: a bar on stderr that appears only once the work has taken a second."""

from __future__ import annotations

import sys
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

    try:
        yield update
    finally:
        if state["bar"] is not None:
            state["bar"].update(state["task"], completed=total)
            state["bar"].stop()


def run_polled(work, poll, update, cancel, interval: float = 0.1):
    """Runs work() (native code that releases the GIL) on a worker thread while this thread calls
    update(poll()) every `interval` seconds: one call for the whole job, so no thread waits at the
    seams between chunks, and still a live bar. Ctrl-C (or any error here) calls cancel(), waits
    for the worker to stop and re-raises. Returns work()'s result; its exception is raised here."""
    import threading

    out: dict = {}

    def target():
        try:
            out["value"] = work()
        except BaseException as e:  # handed to the caller's thread
            out["error"] = e

    t = threading.Thread(target=target, name="sdprt-work", daemon=True)
    t.start()
    try:
        while t.is_alive():
            t.join(interval)
            update(poll())
    except BaseException:  # Ctrl-C, or the bar failing: the worker stops too
        cancel()
        t.join()
        raise
    if "error" in out:
        raise out["error"]
    return out["value"]
