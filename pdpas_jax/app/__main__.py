"""``python -m pdpas_jax.app ...``: the ``pdpas`` command."""

from ._cli import console_main

console_main()
