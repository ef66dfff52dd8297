"""A drop's figures drawn in a forked worker process, beside the main process's other writes.

Matplotlib draws on one core: a short drop's nine figures and the range outputs were ~1.8 s
of a warm ``pdpas process`` of ~3.6-4.0 s (issue 14), while the second core waited.
`figure_workers` forks ``n`` processes when a command that draws figures starts (``pdpas
process``, ``demo``), before JAX has started a backend or any thread (a forked copy of a
process with running threads may deadlock; `start` forks nothing otherwise). Each worker
imports Matplotlib and draws a synthetic figure of each layout (`_figures.warm_jobs`) while
the main process loads and filters the drop, then waits for figures to draw. `FigureWorkers.draw`
deals the drop's figures, largest first (weighed by their number of panels), to the workers
and to the main process, which first writes the range outputs (projected coordinates,
track.kml, the plan view) and then draws its share; the paths come back in reading order. The
workers never call JAX: what needs it (the GPS fixes' tangent-plane position) is computed
before the figures are handed over.

A figure is the same PNG wherever it is drawn (each worker draws on its own `FigurePool`,
which draws what a fresh figure draws; tests/test_figure_workers.py compares the files). A
worker that fails or dies leaves its figures to the main process, which draws them itself
with a `RuntimeWarning`: no figure is lost.

``PDPAS_FIGURE_WORKERS=N`` sets the number (0: everything in the main process); the default
is 1 where the process may run on 2 cores or more, else 0. Linux only (``fork``); elsewhere
the figures are drawn in the main process.
"""

from __future__ import annotations

import contextlib
import os
import sys
import threading
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["figure_workers", "active", "default_count", "FigureWorkers"]

#: Worker processes by default, where the process may use 2 cores or more: one worker and
#: this process share the figures (two workers and this one on 2 cores drew a short drop's
#: figures in 1.22-1.26 s against 1.81-1.86 s here alone, but slowed the load and filter
#: steps they overlap by 0.3 s; see `draw`).
DEFAULT_WORKERS = 1
#: `FigureWorkers.draw`: the weight (figure panels) of what this process does meanwhile (the
#: range outputs: ~0.5 s CPU, Matplotlib's import included, as ~12 panels of a first figure).
MEANWHILE_WEIGHT = 10.0
#: A worker's niceness increment: its import of Matplotlib yields the cores to the load and
#: filter steps of the drop it will draw.
WORKER_NICE = 10

_ACTIVE: FigureWorkers | None = None


def default_count() -> int:
    """``PDPAS_FIGURE_WORKERS`` if set (an integer >= 0), else `DEFAULT_WORKERS` where the
    process may run on that many cores, else 0."""
    env = os.environ.get("PDPAS_FIGURE_WORKERS", "").strip()
    if env:
        try:
            n = int(env)
        except ValueError:
            raise ValueError(f"PDPAS_FIGURE_WORKERS must be an integer >= 0, got {env!r}") from None
        if n < 0:
            raise ValueError(f"PDPAS_FIGURE_WORKERS must be an integer >= 0, got {env!r}")
        return n
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return DEFAULT_WORKERS if cores >= 2 else 0


def _may_fork() -> bool:
    """Linux, one thread, no JAX backend started (`start` forks only then)."""
    if not sys.platform.startswith("linux") or threading.active_count() != 1:
        return False
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - JAX is a dependency
        return True
    return not xla_bridge.backends_are_initialized()


def _serve(conn) -> None:
    """A worker's loop: import Matplotlib and warm its figure pool (`_warm`), then draw each
    batch of figures it is sent (``[(function, args), ...]``), answering ``("ok", paths)`` or
    ``("error", traceback)``, until it receives None or the main process goes away."""
    try:
        _warm(conn)
    except Exception:  # noqa: BLE001 - a warm-up only; a real error shows with the batch
        pass
    while True:
        try:
            batch = conn.recv()
        except (EOFError, OSError, KeyboardInterrupt):
            return
        if batch is None:
            return
        try:
            from ._figures import run_figure_jobs

            conn.send(("ok", run_figure_jobs(batch)))
        except BaseException:  # noqa: BLE001 - everything goes back to the main process
            conn.send(("error", traceback.format_exc()))


def _warm(conn) -> None:
    """Import Matplotlib and draw one synthetic figure of each layout of the pool
    (`_figures.warm_jobs`: axes, tick objects, fonts, text caches), largest first, into a
    temporary folder, until a batch is waiting: the drop's figures then draw on warm layouts
    (a pooled figure draws what a fresh one does)."""
    import tempfile

    from ._figures import run_figure_jobs, warm_jobs

    with tempfile.TemporaryDirectory(prefix="pdpas-figure-worker-") as tmp:
        for job in warm_jobs(tmp):
            if conn.poll():
                return
            run_figure_jobs([job[:2]])


def _worker_main(conn) -> None:
    with contextlib.suppress(OSError):
        os.nice(WORKER_NICE)
    try:
        _serve(conn)
    finally:
        conn.close()


def _send(conn, batch, error: list) -> None:
    try:
        conn.send(batch)
    except (OSError, ValueError) as e:
        error.append(e)


def _failed(reason: str, jobs: list) -> None:
    warnings.warn(
        f"a figure worker failed ({reason}); its {len(jobs)} figures are drawn here",
        RuntimeWarning,
        stacklevel=3,
    )


class FigureWorkers:
    """``n`` forked figure workers (see the module docstring); `close` ends them."""

    def __init__(self, n: int) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        self._workers: list[tuple[Any, Any]] = []  # (process, connection)
        self._used: set[int] = set()  # the workers sent figures
        for _ in range(n):
            parent, child = ctx.Pipe()
            p = ctx.Process(target=_worker_main, args=(child,), daemon=True, name="pdpas-figures")
            p.start()
            child.close()
            self._workers.append((p, parent))

    def __len__(self) -> int:
        return len(self._workers)

    def draw(self, jobs: Sequence[tuple[str, tuple, float]], meanwhile: Callable[[], Any]):
        """Draw ``jobs`` (``(function name, args, weight)`` of `_figures`) in the workers and
        here, after ``meanwhile()``; returns ``(paths in the order of jobs, meanwhile's value)``.

        The jobs are dealt largest weight first, each to the process with the least weight so
        far; this process starts with `MEANWHILE_WEIGHT` for ``meanwhile``. A worker that
        fails (an error, or its process gone) has its jobs drawn here."""
        from ._figures import run_figure_jobs

        n = len(self._workers)
        shares: list[list[int]] = [[] for _ in range(n + 1)]  # the workers', then this one's
        load = [0.0] * n + [MEANWHILE_WEIGHT]
        for i in sorted(range(len(jobs)), key=lambda i: -jobs[i][2]):
            k = load.index(min(load))
            shares[k].append(i)
            load[k] += jobs[i][2]
        for idx in shares:
            idx.sort()  # each process draws its figures in reading order
        here = shares[n]
        # Each share is sent by a thread: a drop's tables are megabytes, more than a pipe
        # holds, and a worker still drawing its warm-up reads them only after it (sent from
        # here, the command waited for it: 0.4 s of a short drop).
        senders: list[tuple[int, list[int], threading.Thread, list]] = []
        for k, idx in enumerate(shares[:n]):
            if not idx:
                continue
            self._used.add(k)
            error: list = []
            t = threading.Thread(
                target=_send, args=(self._workers[k][1], [jobs[i][:2] for i in idx], error),
                name="pdpas-figures-send", daemon=True,
            )  # fmt: skip
            t.start()
            senders.append((k, idx, t, error))
        value = meanwhile()
        paths: list[Any] = [None] * len(jobs)
        if here:
            for i, p in zip(here, run_figure_jobs([jobs[i][:2] for i in here]), strict=True):
                paths[i] = p
        failed: list[int] = []
        for k, idx, t, error in senders:
            t.join()
            if error:
                _failed(f"it could not be sent its figures ({error[0]!r})", idx)
                failed.extend(idx)
                continue
            reason = None
            try:
                status, answer = self._workers[k][1].recv()
            except (EOFError, OSError) as e:
                status, answer, reason = "error", None, f"its process ended ({e!r})"
            if status == "ok" and len(answer) == len(idx):
                for i, p in zip(idx, answer, strict=True):
                    paths[i] = p
                continue
            _failed(reason or (answer.strip().splitlines()[-1] if answer else "no answer"), idx)
            failed.extend(idx)
        if failed:
            failed.sort()
            for i, p in zip(failed, run_figure_jobs([jobs[i][:2] for i in failed]), strict=True):
                paths[i] = p
        return paths, value

    def close(self) -> None:
        """End the workers: one that was never sent a figure is killed at once (it may still
        be importing Matplotlib: a command that failed on its input does not wait for it);
        the others are sent None and joined (killed if one does not end)."""
        for k, (p, conn) in enumerate(self._workers):
            if k in self._used:
                with contextlib.suppress(OSError, ValueError):
                    conn.send(None)
            else:
                p.kill()
        for p, conn in self._workers:
            p.join(timeout=5.0)
            if p.is_alive():  # pragma: no cover - a worker stuck in a draw
                p.kill()
                p.join(timeout=5.0)
            conn.close()
        self._workers = []


def start(n: int | None = None) -> FigureWorkers | None:
    """Fork ``n`` (default `default_count`) figure workers and make them the process's
    `active` ones; None (nothing forked) where ``n`` is 0, figure workers are already active,
    or forking is not safe here (`_may_fork`)."""
    global _ACTIVE
    n = default_count() if n is None else n
    if n <= 0 or _ACTIVE is not None or not _may_fork():
        return None
    _ACTIVE = FigureWorkers(n)
    return _ACTIVE


def stop() -> None:
    """End the `active` workers (nothing if none)."""
    global _ACTIVE
    workers, _ACTIVE = _ACTIVE, None
    if workers is not None:
        workers.close()


def active() -> FigureWorkers | None:
    """The process's figure workers, or None (figures are drawn in the main process)."""
    return _ACTIVE


@contextlib.contextmanager
def figure_workers(n: int | None = None) -> Iterator[FigureWorkers | None]:
    """`start` for the block (None where nothing was forked), `stop` after it."""
    workers = start(n)
    try:
        yield workers
    finally:
        if workers is not None:
            stop()
