"""How the fits run their compiled programs: through a runner the application may install.

Every fit here is one ``jax.jit`` program. A plain call traces the Python function and lowers it
on every new process before the compilation cache can even be consulted; for the aircraft
initial condition (a Levenberg-Marquardt loop and a ``jacfwd``) and the stationary calibration
that costs seconds on each ``pdpas process``. The application keeps whole compiled executables
on disk (``pdpas_jax.app``'s stored executables) and installs its loader here with
:func:`set_program_runner`; this layer cannot import it (it sits above), so it only offers the
hook. Without a runner (a library user), :func:`run_program` is the jitted call itself.

A runner must return exactly what ``jitted(*args, **static)`` returns (the stored executable is
the one that call compiles, so the numbers are identical).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["run_program", "set_program_runner"]

Runner = Callable[..., Any]  # runner(name, jitted, *args, **static) -> jitted(*args, **static)

_runner: Runner | None = None


def set_program_runner(runner: Runner | None) -> Runner | None:
    """Install ``runner`` for the fits' compiled programs (None: plain jitted calls).

    Args:
        runner: ``runner(name, jitted, *args, **static)``, returning
            ``jitted(*args, **static)``: ``name`` names the program (one per function),
            ``args`` are its dynamic arguments (pytrees of arrays or Python scalars) and
            ``static`` its static keyword arguments.

    Returns:
        The runner installed before (to restore it).
    """
    global _runner
    previous, _runner = _runner, runner
    return previous


def run_program(name: str, jitted, *args, **static):
    """``jitted(*args, **static)``, through the installed runner if there is one."""
    if _runner is None:
        return jitted(*args, **static)
    return _runner(name, jitted, *args, **static)
