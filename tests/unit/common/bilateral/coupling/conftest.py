"""Fixtures for the coupling-law tests: the delayed two-mass harness, loaded by file path.

Tests run with --import-mode=importlib and tests/ has no packages, so ``import harness`` would
not resolve; the module is loaded from its file once per session instead.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

HARNESS_NAME = "coupling_harness"


def load_harness() -> ModuleType:
    """The harness module (registered in sys.modules: dataclasses look their module up)."""
    if HARNESS_NAME in sys.modules:
        return sys.modules[HARNESS_NAME]
    spec = importlib.util.spec_from_file_location(
        HARNESS_NAME, Path(__file__).with_name("harness.py")
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[HARNESS_NAME] = module
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def harness() -> ModuleType:
    return load_harness()
