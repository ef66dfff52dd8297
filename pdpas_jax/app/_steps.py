"""Named, timed steps of a processing run, printed as they finish (the CLI's progress log)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import jax


@dataclass
class StepLog:
    """Named, timed steps of a run, printed as they finish."""

    progress: Callable[[str], None] | None = print
    steps: list[dict] = field(default_factory=list)

    def run(self, name: str, fn, *args, **kwargs):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn(*args, **kwargs)
        jax.block_until_ready(out) if _is_jax(out) else None
        dt = time.perf_counter() - t0
        # CPU seconds of the process (all threads): on a shared machine the wall time also
        # counts waiting for a core.
        cpu = time.process_time() - c0
        self.steps.append({"step": name, "seconds": round(dt, 4), "cpu_seconds": round(cpu, 4)})
        if self.progress:
            self.progress(f"  {name:<46s} {dt:7.2f} s")
        return out


def _is_jax(x) -> bool:
    return any(isinstance(leaf, jax.Array) for leaf in jax.tree.leaves(x))
