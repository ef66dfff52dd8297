"""How the fits run their compiled programs: through the runner the application installs
(``pdpas_jax.set_program_runner``, one hook for the estimators below this layer and the fits
here; see ``pdpas_jax._core.compile``). Re-exported so that callers of ``calibration`` find it
where the fits are.
"""

from __future__ import annotations

from pdpas_jax import run_program, set_program_runner

__all__ = ["run_program", "set_program_runner"]
