"""``python -m pdpas_jax.app ...``: the ``pdpas`` command."""

from . import main

raise SystemExit(main())
