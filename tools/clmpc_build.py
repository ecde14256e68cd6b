"""In-tree PEP 517 backend: setuptools, plus mypy when the compiled core is asked for.

``CLMPC_COMPILE=mypyc pip install .`` needs mypy (which ships mypyc) inside pip's isolated
build environment; this wrapper adds it to the build requirements only then, so a plain
``pip install .`` downloads nothing extra. Editable installs are always pure Python.
Everything else is setuptools' own backend.
"""

from __future__ import annotations

import os

from setuptools import build_meta as _setuptools
from setuptools.build_meta import *  # noqa: F403  (re-export the whole backend)

MYPY = "mypy>=1.10"


def _with_mypy(hook, config_settings) -> list[str]:
    # setuptools runs setup.py to list its requirements, before mypy can be there: tell
    # setup.py (CLMPC_NO_COMPILE) to describe the build without compiling anything.
    os.environ["CLMPC_NO_COMPILE"] = "1"
    try:
        requires = hook(config_settings)
    finally:
        del os.environ["CLMPC_NO_COMPILE"]
    if os.environ.get("CLMPC_COMPILE", "").strip().lower() == "mypyc":
        requires = [*requires, MYPY]
    return requires


def get_requires_for_build_wheel(config_settings=None):
    return _with_mypy(_setuptools.get_requires_for_build_wheel, config_settings)


def _pure(hook):
    # An editable install runs the checkout's sources, which the tests replace methods of:
    # it is always pure Python, whatever CLMPC_COMPILE says.
    def run(*args, **kwargs):
        os.environ["CLMPC_NO_COMPILE"] = "1"
        try:
            return hook(*args, **kwargs)
        finally:
            del os.environ["CLMPC_NO_COMPILE"]
    return run


get_requires_for_build_editable = _pure(_setuptools.get_requires_for_build_editable)
prepare_metadata_for_build_editable = _pure(_setuptools.prepare_metadata_for_build_editable)
build_editable = _pure(_setuptools.build_editable)
