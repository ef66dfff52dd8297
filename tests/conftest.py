"""Test configuration: navigation runs in float64 (the library itself never flips this).

Compilations are shared through one persistent compilation cache per test run: a temporary
folder made by the run's first process (the controller of ``pytest -n 2``, or the only process)
and removed when it ends, so the workers of one run, and the ``pdpas`` processes the tests start,
compile each program once between them. Measured on 195 tests: 768 s with a new cache, 290 s with
one a previous process filled. It never reaches the user's ``~/.cache``; a ``PDPAS_CACHE_DIR``
set outside the run is used as it is (``off`` runs every test without the cache)."""

import os
import shutil
import tempfile

import jax

jax.config.update("jax_enable_x64", True)

_RUN_CACHE_ENV = "PDPAS_TEST_RUN_CACHE"  # the folder this run made (removed at its end)


def pytest_configure(config):
    if hasattr(config, "workerinput"):  # an xdist worker: the controller made the folder
        pass
    elif "PDPAS_CACHE_DIR" not in os.environ:
        folder = tempfile.mkdtemp(prefix="pdpas-test-cache-")
        os.environ["PDPAS_CACHE_DIR"] = os.environ[_RUN_CACHE_ENV] = folder
    from pdpas_jax.app import enable_compilation_cache

    enable_compilation_cache()  # in this process too, not only in the CLI's


def pytest_unconfigure(config):
    folder = os.environ.get(_RUN_CACHE_ENV)
    if folder and not hasattr(config, "workerinput"):
        shutil.rmtree(folder, ignore_errors=True)
