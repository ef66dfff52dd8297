"""XLA compiler options of the big programs (the filter and smoother, the initial-condition and
stationary fits): a first run's time is nearly all their compilation.

XLA on CPU compiles every fusion of a program to machine code. Its MLIR fusion emitters (the
default of jaxlib 0.10) cost about twice the compile time of its classic LLVM IR emitters on these
programs, which are hundreds of small fusions in nested loops. Measured on a simulated short CDS
drop (``experiments/bench_compile.py``, CPU seconds of the compilation, median of two, shared
2-core machine): the best method's filter and smoother 11.9 -> 6.4 (659 -> 552 fusions; its run
0.21 -> 0.17 s), the aircraft initial condition 1.54 -> 0.67, the rigging solve 1.29 -> 0.76, the
stationary calibration 0.91 -> 0.50. ``pdpas process`` of that drop with an empty cache
(median of 3, load ~2): 16.3 -> 11.1 s wall, 23.8 -> 14.5 CPU s; warm 4.0 s either way.

Not bit for bit: the classic emitters fuse differently, and both contract ``a * b + c`` into a
fused multiply-add where the product has one use, so the last bits of a result depend on the
fusions around it (an arctangent also differs in a few last bits). On that drop the smoothed
trajectory moved by ~1e-12 m in height, one last bit of latitude (~1e-16 rad, ~1e-9 m of
northing) and ~1e-15 of a quaternion; the sigmas by up to ~1e-8 of themselves (an outage's
variance carries its rounding, see ``mr_smooth``). The options are set on the ``jax.jit`` of each
program (``compiler_options``), so a stored executable and a plain call compile it the same way;
nothing global changes. Since then they are also on the strapdown (``mechanize``), the paper's
and ``pdpas refit``'s Euler-IC window programs, the Euler-IC and joint solves and the fit
method's backward INS (``pdpas process --compare`` first run 80 -> 31.5 s, a refit window's
compile 24 -> 7.7 s and its warm fit 14 -> 8.5 ms; results within ~1e-9 m, ~1e-13 deg).

Not on vmapped programs (the campaign's batch, the batched Euler-IC and joint solves): their
LAPACK calls are batched, and jaxlib 0.10's batched LAPACK kernels hand their subtasks to the
intra-op thread pool they themselves run on and wait; a vmapped joint fit compiled with these
options hung with two such kernels (an eigendecomposition and an LU) holding both threads of a
2-core machine (``experiments/calibration_study.py``, seen with gdb). They keep XLA's default
emitters, the configuration campaigns and calibrations were measured with. A campaign's drops
therefore differ from ``pdpas process`` of the same drop in the last bits (within the 1e-6 m of
``tests/test_campaign.py``).

The option exists in jaxlib 0.10 (checked); an XLA that lacks it rejects the compilation ("No
such compile option"), so an older jaxlib gets no options (its default emitters, as before).
Not tried on an accelerator (``xla_cpu_*`` options are fields of the debug options XLA shares
between its backends, which a GPU compilation should accept and ignore).

A second option keeps the matrix products out of YNNPACK fusions
(``xla_cpu_experimental_ynn_fusion_type`` set to the empty list). jaxlib 0.10 hands some
products of these programs to YNNPACK, which builds (and simplifies) its loop pipelines on the
first run of an executable in a process, not at compilation: seen with ``perf`` as ``slinky::``
simplifier frames during the first call only. A ``pdpas refit`` window fit of a short CDS drop
(200 Hz, 5 s) took 52-57 ms on its first call in a process and 10-14 ms on the next, with the
executable stored, loaded or freshly compiled alike; with the option 14-15 ms, then 9-12 ms
(the paper's re-fit in ``pdpas process --compare``: 0.06-0.09 -> 0.03-0.06 s). The filter and
smoother and a warm ``pdpas process`` were unchanged within the noise (27 states at 20 Hz, one
thread: 6.8-8.3 us/sample either way on a busy machine); the smoothed trajectory moved by at most
7e-9 m (a sigma), the fit method's by 1e-9 m, the paper method's not at all. Set only for the
jaxlib minor version it was checked on (an experimental flag: a later XLA may drop it and
would then reject every compilation with it).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

__all__ = ["COMPILER_OPTIONS", "run_program", "set_program_runner"]


def _options() -> dict:
    import jaxlib

    version = tuple(int(x) for x in re.findall(r"\d+", jaxlib.__version__)[:2])
    if version < (0, 10):
        return {}
    options: dict = {"xla_cpu_use_fusion_emitters": False}
    if version == (0, 10):
        options["xla_cpu_experimental_ynn_fusion_type"] = ""
    return options


#: ``compiler_options`` for ``jax.jit`` of the application's big programs (module docstring).
COMPILER_OPTIONS: dict = _options()


# ------------------------------------------------------------------ how programs are run
#
# Every estimator and fit here is one ``jax.jit`` program. A plain call traces the Python
# function and lowers it on every new process before the compilation cache can even be
# consulted: for the aircraft initial condition (a Levenberg-Marquardt loop and a ``jacfwd``),
# the stationary calibration or the yaw bank of a flight that costs seconds on each ``pdpas
# process``. The application keeps whole compiled executables on disk (``pdpas_jax.app``'s
# stored executables) and installs its loader with :func:`set_program_runner`; the layers
# below it cannot import it, so this lowest layer only offers the hook. Without a runner (a
# library user), :func:`run_program` is the jitted call itself. A runner must return exactly
# what ``jitted(*args, **static)`` returns (the stored executable is the one that call
# compiles, so the numbers are identical).

Runner = Callable[..., Any]  # runner(name, jitted, *args, **static) -> jitted(*args, **static)

_runner: list[Runner | None] = [None]


def set_program_runner(runner: Runner | None) -> Runner | None:
    """Install ``runner`` for the compiled programs of the estimators and fits (None: plain
    jitted calls).

    Args:
        runner: ``runner(name, jitted, *args, **static)``, returning
            ``jitted(*args, **static)``: ``name`` names the program (one per function),
            ``args`` are its dynamic arguments (pytrees of arrays or Python scalars) and
            ``static`` its static keyword arguments.

    Returns:
        The runner installed before (to restore it).
    """
    previous, _runner[0] = _runner[0], runner
    return previous


def run_program(name: str, jitted, *args, **static):
    """``jitted(*args, **static)``, through the installed runner if there is one."""
    runner = _runner[0]
    if runner is None:
        return jitted(*args, **static)
    return runner(name, jitted, *args, **static)
