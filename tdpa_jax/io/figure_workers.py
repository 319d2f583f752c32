"""Processes that draw a run's per-case figures beside this one (``plots.deferred`` entries).

A case figure takes a quarter of a second of matplotlib; the default study draws nine. ``FigureWorkers(n)``
starts n - 1 spawned processes (not forked: the caller's jax runtime has threads) as a context manager,
so that their imports overlap the caller's compilation and run, and ``encode_all`` then hands them the
deferred figures while this process draws from the other end of the queue. The bytes are the same as
drawn in one process (a test). A script that asks for more than one process needs the usual
``if __name__ == "__main__":`` guard of multiprocessing (the CLI has it); a script read from stdin,
which a spawned process cannot re-import, draws in this process only.
"""
from __future__ import annotations

import os
import sys
from collections import deque

from . import plots


def _spawn_can_import_main() -> bool:
    """A spawned process re-imports the caller's ``__main__`` from its file: impossible for ``<stdin>``;
    a notebook has no file and needs none."""
    path = getattr(sys.modules.get("__main__"), "__file__", None)
    return path is None or os.path.exists(path)


def _warm_up():
    """Import matplotlib and draw a label with mathtext once, so a worker's first figure costs no more
    than the others."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1))
    ax = fig.subplots()
    ax.plot([0, 1], label=r"$E_{in}^S$")
    ax.legend()
    plots.encode(fig)


class FigureWorkers:
    """``processes`` drawing processes, this one included (1: no workers). See the module docstring."""

    def __init__(self, processes: int = 1):
        self.processes = max(1, int(processes))
        self._pool = None

    def __enter__(self) -> FigureWorkers:
        if self.processes > 1 and _spawn_can_import_main():
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(self.processes - 1, mp_context=multiprocessing.get_context("spawn"),
                                             initializer=_warm_up)
            for _ in range(self.processes - 1):  # start every worker now, not at the first figure
                self._pool.submit(int)
        return self

    def __exit__(self, *exc):
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)
            self._pool = None

    def encode_all(self, figures: dict, fmt: str = "png") -> dict[str, bytes]:
        """Every entry's file bytes, in the dict's order; the deferred ones shared with the workers."""
        from concurrent.futures.process import BrokenProcessPool

        lazy = deque(name for name, entry in figures.items() if callable(entry))
        if self._pool is None or len(lazy) < 2:
            return {name: plots.encode(entry, fmt) for name, entry in figures.items()}
        queued_per_worker = 2  # so that no worker waits while this process draws
        done, submitted = {}, {}

        def broken(jobs) -> bool:
            return any(job.done() and isinstance(job.exception(), BrokenProcessPool) for job in jobs)

        def top_up():
            busy = sum(not job.done() for job in submitted.values())
            while lazy and busy < queued_per_worker * (self.processes - 1) and not broken(submitted.values()):
                name = lazy.popleft()
                submitted[name] = self._pool.submit(plots.encode, figures[name], fmt)
                busy += 1

        top_up()
        for name, entry in figures.items():
            if not callable(entry):
                done[name] = plots.encode(entry, fmt)
        while lazy:  # this process draws from the back of the queue, the workers from the front
            name = lazy.pop()
            done[name] = plots.encode(figures[name], fmt)
            top_up()
        for name, job in submitted.items():  # a worker that died costs only time: its figures are drawn here
            done[name] = plots.encode(figures[name], fmt) if broken([job]) else job.result()
        return {name: done[name] for name in figures}
