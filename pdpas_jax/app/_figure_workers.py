"""A drop's figures drawn in a forked worker process, beside the main process's other writes.

Matplotlib draws on one core: a short drop's nine figures and the range outputs were ~1.8 s
of a warm ``pdpas process`` of ~3.6-4.0 s (issue 14), while the second core waited.
`figure_workers` forks ``n`` processes when a command that draws figures starts (``pdpas
process``, ``demo``), before JAX has started a backend or any thread (a forked copy of a
process with running threads may deadlock; `start` forks nothing otherwise). Each worker
imports Matplotlib and draws a synthetic figure of each layout (`_figures.warm_jobs`) while
the main process loads and filters the drop, then waits for figures to draw.

`FigureWorkers.draw` sends every worker the drop's figures; each process then *claims* them
one at a time from a table in shared memory, largest first (`_Claims`): a worker as soon as
it has the batch, the main process once it has written the range outputs (projected
coordinates, track.kml, the plan view). The paths come back in reading order. Claimed rather
than dealt in advance: on a busy machine the worker (niced) draws fewer and the command does
not wait for it (two CPU-bound jobs beside a short drop: figures 2.5 s with or without the
worker; dealt in advance, the starved worker's share took 19-21 s). The workers never call
JAX: what needs it (the GPS fixes' tangent-plane position) is computed before the figures are
handed over.

A figure is the same PNG wherever it is drawn (each worker draws on its own `FigurePool`,
which draws what a fresh figure draws; tests/test_figure_workers.py compares the files). A
worker that fails, dies, or is still drawing a figure well after the main process has run
out of figures (`STRAGGLER_WAIT_S`) is ended, and the main process draws its figures itself
with a `RuntimeWarning`: no figure is lost.

``PDPAS_FIGURE_WORKERS=N`` sets the number (0: everything in the main process); the default
is 1 where the process may run on 2 cores or more, else 0. Linux only (``fork``); elsewhere
the figures are drawn in the main process.
"""

from __future__ import annotations

import contextlib
import functools
import os
import sys
import threading
import time
import traceback
import warnings
from collections.abc import Callable, Iterator, Sequence
from typing import Any

__all__ = ["figure_workers", "active", "default_count", "FigureWorkers"]

#: Worker processes by default, where the process may run on 2 cores or more: one worker and
#: this process share the figures (with two workers beside it on 2 cores, dealt their shares
#: in advance, the figures were drawn faster but the load and filter steps they overlap took
#: 0.3 s longer).
DEFAULT_WORKERS = 1
#: A worker's niceness increment: its import and warm-up yield the cores to the command's own
#: steps; on a busy machine it draws fewer figures (they are claimed, not dealt: `draw`).
WORKER_NICE = 10
#: Figures one `FigureWorkers.draw` may hand out (a drop has 9-13).
MAX_JOBS = 64
#: `FigureWorkers.draw`: how long this process waits, after drawing every figure left, for a
#: worker still drawing one it claimed, at least (and twice its own slowest figure at most
#: more); then the worker is ended and its figures drawn here.
STRAGGLER_WAIT_S = 0.3
#: s a process waits for the claim table's lock (held for microseconds) before it takes the
#: table as lost (its holder died with it) and draws every figure left itself
LOCK_TIMEOUT_S = 5.0

_ACTIVE: FigureWorkers | None = None


def default_count() -> int:
    """``PDPAS_FIGURE_WORKERS`` if set (an integer >= 0), else `DEFAULT_WORKERS` where the
    process may run on 2 cores or more, else 0."""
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
    """Linux, one thread, no JAX backend started (`start` forks only then).

    It imports JAX (the command needs it anyway): the worker inherits the imported module
    rather than importing it again (forked before JAX's import, a warm ``pdpas process`` of
    the short drop took 0.3 s more CPU and no less wall time)."""
    if not sys.platform.startswith("linux") or threading.active_count() != 1:
        return False
    from jax._src import xla_bridge

    return not xla_bridge.backends_are_initialized()


def _serve(conn, claims: _Claims, me: int) -> None:
    """A worker's loop: import Matplotlib and warm its figure pool (`_warm`), then, for each
    batch it is sent (``(number, [(function, args), ...], order)``), draw the figures it
    claims (`_Claims`) and answer ``(number, "ok", {index: path})`` or ``(number, "error",
    traceback)``, until it receives None or the main process goes away."""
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
        number, jobs, order = batch
        try:
            from ._figures import run_claimed

            conn.send((number, "ok", run_claimed(jobs, functools.partial(claims.claim, order, me))))
        except BaseException:  # noqa: BLE001 - everything goes back to the main process
            conn.send((number, "error", traceback.format_exc()))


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


def _worker_main(conn, claims: _Claims, me: int) -> None:
    with contextlib.suppress(OSError):
        os.nice(WORKER_NICE)
    try:
        _serve(conn, claims, me)
    finally:
        conn.close()


class _Claims:
    """Which process draws which figure of the current batch: a table in shared memory,
    made before the fork (the workers inherit it). ``owner[i]``: 0 free, -1 this process,
    k + 1 worker k. A process claims the first free figure of the batch's order (largest
    first) under the lock, draws it, and claims the next: the figures are shared as fast
    as each process draws, whatever the machine's load."""

    HERE = -1

    def __init__(self, ctx) -> None:
        self.owner = ctx.Array("i", MAX_JOBS, lock=False)
        self.lock = ctx.Lock()

    @contextlib.contextmanager
    def _held(self):
        # a worker killed while it held the lock (a straggler, or a crash) never releases it
        if not self.lock.acquire(timeout=LOCK_TIMEOUT_S):
            raise _ClaimsLost("the figure claims' lock was not released")
        try:
            yield
        finally:
            self.lock.release()

    def reset(self, n: int) -> None:
        with self._held():
            for i in range(MAX_JOBS):
                self.owner[i] = 0 if i < n else self.HERE  # past the batch: never free

    def claim(self, order: Sequence[int], who: int) -> int | None:
        with self._held():
            for i in order:
                if self.owner[i] == 0:
                    self.owner[i] = who
                    return i
        return None

    def owned(self, who: int, n: int) -> list[int]:
        with self._held():
            return [i for i in range(n) if self.owner[i] == who]


class _ClaimsLost(RuntimeError):
    """The claim table's lock is held by a process that is gone."""


def _send(conn, batch, error: list) -> None:
    try:
        conn.send(batch)
    except (OSError, ValueError) as e:
        error.append(e)


_STILL_DRAWING = "still drawing"  # `FigureWorkers._answer`'s reason for a straggler


def _failed(reason: str, jobs: list) -> None:
    # a straggler is slow (a busy machine: the worker is niced), not broken
    what = "was too slow" if reason.startswith(_STILL_DRAWING) else "failed"
    warnings.warn(
        f"a figure worker {what} ({reason}); its {len(jobs)} figures are drawn here",
        RuntimeWarning,
        stacklevel=3,
    )


class FigureWorkers:
    """``n`` forked figure workers (see the module docstring); `close` ends them."""

    def __init__(self, n: int) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("fork")
        self._claims = _Claims(ctx)
        self._workers: list[tuple[Any, Any]] = []  # (process, connection)
        self._used: set[int] = set()  # the workers sent figures
        self._number = 0  # the batches sent
        self._senders: dict[int, threading.Thread] = {}  # the last batch's, per worker
        self._lost = False  # the claim table's lock died with a worker: draw here only
        for k in range(n):
            parent, child = ctx.Pipe()
            p = ctx.Process(
                target=_worker_main, args=(child, self._claims, k + 1), daemon=True,
                name="pdpas-figures",
            )  # fmt: skip
            p.start()
            child.close()
            self._workers.append((p, parent))

    def __len__(self) -> int:
        return len(self._workers)

    def draw(self, jobs: Sequence[tuple[str, tuple, float]], meanwhile: Callable[[], Any]):
        """Draw ``jobs`` (``(function name, args, weight)`` of `_figures`) in the workers and
        here, after ``meanwhile()``; returns ``(paths in the order of jobs, meanwhile's value)``.

        Every process claims the figures one at a time, largest weight first (`_Claims`):
        the workers from when they receive the batch (after the warm-up figure they are
        drawing), this process once ``meanwhile`` is done. A worker still drawing a figure
        `STRAGGLER_WAIT_S` (or twice this process's slowest figure, if longer) after this
        process ran out of figures, or one that fails (an error, its process gone), is ended
        and its figures drawn here."""
        from ._figures import run_claimed, run_figure_jobs

        n = len(jobs)
        if n > MAX_JOBS or self._lost or not self._workers:  # more than a drop has, or lost
            return run_figure_jobs([j[:2] for j in jobs]), meanwhile()
        order = sorted(range(n), key=lambda i: -jobs[i][2])
        self._number += 1
        batch = (self._number, [j[:2] for j in jobs], order)
        try:
            self._claims.reset(n)
        except _ClaimsLost:
            self._lose()
            return run_figure_jobs(batch[1]), meanwhile()
        # Sent by a thread each: a drop's tables are megabytes, more than a pipe holds, and a
        # worker still drawing its warm-up reads them only after it.
        senders = {}
        for k, (p, conn) in enumerate(self._workers):
            if not p.is_alive():
                continue
            t = threading.Thread(target=_send, args=(conn, batch, []), daemon=True,
                                 name="pdpas-figures-send")  # fmt: skip
            t.start()
            senders[k] = self._senders[k] = t
            self._used.add(k)
        value = meanwhile()
        paths: list[Any] = [None] * n
        slowest = [0.0]

        drawn: set[int] = set()

        def claim():
            i = self._claims.claim(order, _Claims.HERE)
            if i is not None:
                drawn.add(i)
            return i

        try:
            for i, p in _timed(run_claimed, batch[1], claim, slowest).items():
                paths[i] = p
            # every figure is claimed: who has which is final (read before any worker ends)
            owned_by = {k: self._claims.owned(k + 1, n) for k in senders}
        except _ClaimsLost:  # the workers are ended and the rest is drawn here
            self._lose()
            rest = [i for i in range(n) if i not in drawn]
            for i, p in run_claimed(batch[1], _each(rest)).items():
                paths[i] = p
            return paths, value
        deadline = time.perf_counter() + max(STRAGGLER_WAIT_S, 2.0 * slowest[0])
        redraw: list[int] = []
        for k, owned in owned_by.items():
            if not owned:
                continue  # it drew nothing (its answer, empty, is skipped with the next batch)
            reason = self._answer(k, deadline, owned, paths)
            if reason is not None:
                _failed(reason, owned)
                self._end(k)
                redraw.extend(owned)
        if redraw:
            redraw.sort()
            again = run_claimed(batch[1], _each(redraw))
            for i, p in again.items():
                paths[i] = p
        return paths, value

    def _answer(self, k: int, deadline: float, owned: list[int], paths: list) -> str | None:
        """Worker ``k``'s answer to the current batch, its paths put in ``paths``; or why
        there is none by ``deadline``."""
        conn = self._workers[k][1]
        while True:
            left = deadline - time.perf_counter()
            try:
                if not conn.poll(max(left, 0.0)):
                    return f"{_STILL_DRAWING} its {len(owned)} figures when the others were done"
                number, status, answer = conn.recv()
            except (EOFError, OSError) as e:
                return f"its process ended ({e!r})"
            if number != self._number:
                continue  # the answer to an earlier batch, in which it drew nothing
            if status == "ok" and sorted(answer) == owned:
                for i, p in answer.items():
                    paths[i] = p
                return None
            return answer.strip().splitlines()[-1] if status == "error" else "a wrong answer"

    def _lose(self) -> None:
        """The claim table is lost: every worker is ended; this process draws from now on."""
        warnings.warn(
            "the figure workers' claim table was lost; the figures are drawn here",
            RuntimeWarning,
            stacklevel=3,
        )
        self._lost = True
        for k in range(len(self._workers)):
            self._end(k)

    def _end(self, k: int) -> None:
        """Kill worker ``k`` (a straggler or a failure): it draws nothing more."""
        p, conn = self._workers[k]
        p.kill()
        p.join(timeout=5.0)
        self._used.discard(k)

    def close(self) -> None:
        """End the workers: one that was never sent a figure is killed at once (it may still
        be importing Matplotlib: a command that failed on its input does not wait for it);
        the others are sent None and joined (killed if one does not end)."""
        for k, (p, conn) in enumerate(self._workers):
            sender = self._senders.get(k)
            idle = sender is None or not sender.is_alive()  # else its batch is still unread
            if k in self._used and p.is_alive() and idle:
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


def _each(indices) -> Callable[[], int | None]:
    """A claim function that hands out ``indices`` in turn, then None."""
    it = iter(indices)
    return lambda: next(it, None)


def _timed(run, jobs, claim, slowest: list) -> dict:
    """``run(jobs, claim)``, with ``slowest[0]`` the longest time between two claims."""
    last = [time.perf_counter()]

    def timed_claim():
        now = time.perf_counter()
        slowest[0] = max(slowest[0], now - last[0])
        last[0] = now
        return claim()

    return run(jobs, timed_claim)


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
