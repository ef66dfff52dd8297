"""Output paths built from data: safe names, confinement to OUT, and all-or-nothing publishing.

Drop names come from ``drop.toml`` files written by other teams and tools, so they are data,
not paths. Every command that names an output after data goes through this module:

* `slug` turns a name into one path component: ASCII letters, digits, ``-``, ``_`` and ``.``
  (accents are stripped, every other run of characters becomes one ``_``), no leading ``.``,
  ``-`` or ``_``, no trailing ``.`` or ``_``, at most `SLUG_MAX` characters; an empty result
  falls back to the slug of the drop's folder name, else ``"drop"``. Names that pdpas itself
  writes into OUT (``campaign.csv``, ...) and Windows device names get a ``_`` appended.
* `OutputNames` makes the slugs unique within one campaign, across all its ``--batch-size``
  batches and case-insensitively (``name``, ``name-2``, ``name-3``, ...); each rename is
  reported.
* `confine` resolves a path (symbolic links included) and refuses one outside OUT with a
  `DropError` (exit status 2) before anything is written.
* `OutputSet` is one run's writing transaction on OUT: every output is built in a staging
  folder ``OUT/.pdpas-tmp-<host>-<pid>-<hex>-<label>`` and only `OutputSet.publish` moves the
  entries into OUT, under an exclusive lock on the folder OUT itself (``fcntl.flock`` on its
  descriptor: no lock file; a second run on the same OUT waits for it). The staging folder
  holds a ``.pdpas-complete`` marker while it is being published: a run killed in the middle
  of publishing is completed by the next run on OUT (roll forward), one killed before is
  removed. So after any interruption OUT
  holds the previous complete outputs (or, for an output never written before, none), and two
  concurrent runs end with one run's complete outputs (the last to publish), never a mixture.
  SIGTERM is turned into an exception while a transaction is open, so that the staging folder
  is removed as for Ctrl-C; SIGKILL leaves it for the next run to remove.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import sys
import threading
import unicodedata
from collections.abc import Callable, Iterator
from pathlib import Path

from .._core.errors import DropError
from .._data.io import (
    _json_writer,
    clean_stale,
    pause_point,
    replace_files,
    swap_in,
    temp_name,
)

__all__ = ["OutputNames", "OutputSet", "confine", "slug"]

SLUG_MAX = 80  # characters (ASCII: bytes); far below every file system's 255-byte limit
COMPLETE_MARKER = ".pdpas-complete"
# Names pdpas writes into OUT itself, and device names Windows refuses as file names.
RESERVED = {
    "campaign.csv",
    "campaign_spread.csv",
    "campaign.html",
    "campaign_errors.png",
    "montecarlo.json",
    "montecarlo_drops.csv",
    "montecarlo.png",
    *("con", "prn", "aux", "nul"),
    *(f"com{i}" for i in range(1, 10)),
    *(f"lpt{i}" for i in range(1, 10)),
}
_BAD = re.compile(r"[^A-Za-z0-9._-]+")


def slug(name: object, fallback: object = None) -> str:
    """One safe path component for ``name`` (the rules are in the module docstring).

    Args:
        name: a drop name as read from data (any string; None or non-strings are converted).
        fallback: used when ``name`` slugs to nothing (typically the drop folder's name).

    Returns:
        A non-empty name matching ``[A-Za-z0-9][A-Za-z0-9._-]*`` of at most `SLUG_MAX`
        characters.
    """
    for cand in (name, fallback):
        if cand is None:
            continue
        text = unicodedata.normalize("NFKD", str(cand))
        text = "".join(c for c in text if not unicodedata.combining(c))
        text = _BAD.sub("_", text).lstrip("._-")[:SLUG_MAX].rstrip("._")
        if text:
            if text.lower() in RESERVED or text.split(".")[0].lower() in RESERVED:
                text = text[: SLUG_MAX - 1] + "_"
            return text
    return "drop"


class OutputNames:
    """Unique output folder names within one campaign (across all its batches).

    ``claim(name, fallback)`` returns the `slug` of ``name``, with ``-2``, ``-3``, ... appended
    when that slug (compared case-insensitively) was already given out, and records the rename
    in `renamed` when the result differs from ``name``."""

    def __init__(self, say: Callable[[str], None] | None = None):
        self._taken: set[str] = set()
        self.renamed: dict[str, str] = {}  # output name -> the original name (renamed only)
        self.original: dict[str, str] = {}  # output name -> the original name (all)
        self.say = say

    def claim(self, name: object, fallback: object = None) -> str:
        base = slug(name, fallback)
        out, k = base, 1
        while out.lower() in self._taken:
            k += 1
            tail = f"-{k}"
            out = base[: SLUG_MAX - len(tail)].rstrip("._") + tail
        self._taken.add(out.lower())
        original = "" if name is None else str(name)
        self.original[out] = original
        if out != original:
            self.renamed[out] = original
            if self.say:
                why = "already used in this campaign" if out != base else "not a safe name"
                self.say(f"  output name: drop {original!r} is written as {out!r} ({why})")
        return out


def confine(root: str | os.PathLike, *parts: str) -> Path:
    """``root / parts...``, refused unless it resolves (symbolic links followed) inside
    ``root``.

    Raises:
        DropError: the path would leave ``root`` (``..``, an absolute part, a NUL, or a
            symbolic link pointing outside).
    """
    base = Path(root)
    p = base.joinpath(*parts)
    if any("\x00" in s for s in parts) or any(Path(s).is_absolute() for s in parts):
        raise DropError(f"refusing to write {p!s}: the path leaves the output folder {base!s}")
    real_root = base.resolve()
    real = p.resolve()
    if real != real_root and not real.is_relative_to(real_root):
        raise DropError(
            f"refusing to write {p!s}: it resolves to {real!s}, outside the output folder "
            f"{real_root!s}"
        )
    return p


@contextlib.contextmanager
def _lock(out: Path, say: Callable[[str], None] | None, wait: bool = True) -> Iterator[bool]:
    """An exclusive ``flock`` on the folder ``OUT`` itself (no lock file is left in OUT; the
    lock goes with the process when it dies); yields whether it is held (always, with
    ``wait``)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover - not POSIX: no lock (documented)
        yield True
        return
    fd = os.open(out, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            if not wait:
                yield False
                return
            if say:
                say(f"  waiting for another pdpas run writing {out} ...")
            fcntl.flock(fd, fcntl.LOCK_EX)
        yield True
    finally:
        os.close(fd)  # closing releases the lock


class Terminated(BaseException):
    """Raised by the SIGTERM handler while an `OutputSet` is open (exit status 143)."""


def _on_sigterm(signum, frame):
    raise Terminated(f"terminated by signal {signum}")


def _recover(out: Path) -> None:
    """Finish what killed runs left in ``out`` (under the lock): a staging folder with the
    complete marker is published (roll forward); other stale temporary entries are removed.

    The marker is written only under the lock, by the run publishing, so a marker seen while
    holding the lock is a publish that no longer runs, whether or not its process still looks
    alive: a run killed with SIGKILL releases its lock (the kernel closes its files) a moment
    before it becomes a zombie, and the run waiting for the lock wakes in that moment."""
    for p in sorted(out.glob(".pdpas-tmp-*")):
        if p.is_dir() and not p.is_symlink() and (p / COMPLETE_MARKER).is_file():
            _publish_entries(p, out)
    clean_stale(out)


def _publish_entries(stage: Path, out: Path, last: tuple[str, ...] = ()) -> None:
    """Move every entry of ``stage`` (but the marker) into ``out``; the names in ``last``
    after the others. Idempotent: an entry already moved is no longer in ``stage``."""
    names = sorted(n for n in os.listdir(stage) if n != COMPLETE_MARKER)
    names = [n for n in names if n not in last] + [n for n in last if n in names]
    for k, name in enumerate(names):
        dst = confine(out, name)
        swap_in(stage / name, dst)
        if k == 0:
            pause_point("publish-mid")
    shutil.rmtree(stage, ignore_errors=True)


class OutputSet:
    """One run's all-or-nothing writes into ``out`` (see the module docstring).

    Use as a context manager::

        with OutputSet(out, "campaign") as outs:
            folder = outs.path("drop-a")  # OUT/.pdpas-tmp-.../drop-a, checked
            ...write into folder...
            outs.publish()                # everything appears in OUT at once

    Leaving the block without `publish` (an exception, Ctrl-C, SIGTERM) removes the staging
    folder and leaves OUT as it was.

    Args:
        out: the output folder (created if needed; it must not be a path pdpas refuses).
        label: a word in the staging folder's name.
        say: line printer for the waiting-for-the-lock note (None: quiet).
    """

    def __init__(
        self, out: str | os.PathLike, label: str = "run", say: Callable[[str], None] | None = None
    ):
        self.out = Path(out)
        self.label = slug(label, "run")
        self.say = say
        self.stage: Path | None = None
        self._old_handler = None
        self.published = False

    def __enter__(self) -> OutputSet:
        self.out.mkdir(parents=True, exist_ok=True)
        with _lock(self.out, self.say, wait=False) as held:
            if held:  # else another run is publishing; it recovers before it does
                _recover(self.out)
        self.stage = self.out / temp_name("tmp", self.label)
        self.stage.mkdir()
        if threading.current_thread() is threading.main_thread():
            self._old_handler = signal.signal(signal.SIGTERM, _on_sigterm)
        return self

    def path(self, *parts: str) -> Path:
        """Where to write the entry ``parts`` (relative to OUT), inside the staging folder;
        both that path and its final place ``OUT/parts`` are checked with `confine`."""
        assert self.stage is not None, "use OutputSet as a context manager"
        confine(self.out, *parts)
        return confine(self.stage, *parts)

    def publish(self, last: tuple[str, ...] = ()) -> None:
        """Move every staged entry into OUT under the lock (``last``: names moved after the
        others, such as the campaign table that lists them)."""
        assert self.stage is not None
        pause_point("before-publish")
        # Ctrl-C and SIGTERM wait until every entry is in place, then take effect.
        pending: list[int] = []
        main = threading.current_thread() is threading.main_thread()
        handlers = {}
        if main:
            for sig in (signal.SIGINT, signal.SIGTERM):
                handlers[sig] = signal.signal(sig, lambda signum, frame: pending.append(signum))
        try:
            with _lock(self.out, self.say):
                _recover(self.out)  # a run killed while publishing: completed first
                (self.stage / COMPLETE_MARKER).write_text(str(os.getpid()), encoding="utf-8")
                _publish_entries(self.stage, self.out, last)
            self.published = True
        finally:
            for sig, h in handlers.items():
                signal.signal(sig, h)
        if signal.SIGTERM in pending:
            raise Terminated("terminated while publishing (completed first)")
        if signal.SIGINT in pending:
            raise KeyboardInterrupt

    def __exit__(self, exc_type, exc, tb) -> None:
        if self.stage is not None and not self.published:
            if (self.stage / COMPLETE_MARKER).is_file():
                pass  # a publish that failed half-way: the next run on OUT completes it
            else:
                shutil.rmtree(self.stage, ignore_errors=True)
        if self._old_handler is not None:
            signal.signal(signal.SIGTERM, self._old_handler)
            self._old_handler = None
        if exc_type is Terminated:
            print(f"pdpas: terminated; {self.out} left as it was", file=sys.stderr)
            raise SystemExit(143)


def retarget_report(staged: Path, final: Path) -> None:
    """``summary.json``'s ``report`` names the staged folder; point it at the final one."""
    path = staged / "summary.json"
    summary = json.loads(path.read_text(encoding="utf-8"))
    summary["report"] = str(final / "report.html")
    replace_files(staged, {"summary.json": _json_writer(summary)})
