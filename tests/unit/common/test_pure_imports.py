"""The pure modules of common import without the simulator, transport, vision or plotting stacks.

Each module is imported in a fresh interpreter (the test process itself has imported plenty),
which then reports which forbidden top-level packages ended up in ``sys.modules``.
Add new pure modules to PURE_MODULES; modules not written yet are skipped, except REQUIRED ones.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

PURE_MODULES: tuple[str, ...] = (
    "common.geometry",
    "common.camera",
    "common.observer",
    "common.control",
    "common.models",
    "common.messages",
    "common.config",
    "common.stability",
    "common.stability_theory",
    "common.theory_report",
    "common.verdict",
    "common.safety",
    "common.security",
    "common.vision.markers",
    "common.coupling",
    "common.quaternion",
    "common.commands",
    "common.pose_ekf",
    "common.skeleton",
    "common.human",
    "common.ft_sensor",
    "common.trajectory",
    "common.impedance",
    "common.hybrid_control",
    "common.motion_control",
    "common.arm_controller",
    "common.human_stream",
    "common.endpoint",
    "netem.policy",
    "netem.delay_line",
)
REQUIRED_MODULES: frozenset[str] = frozenset({"common.geometry", "common.camera"})
FORBIDDEN_PACKAGES: tuple[str, ...] = ("pybullet", "zenoh", "cv2", "matplotlib")

REPO_ROOT = Path(__file__).resolve().parents[3]
PROBE_TIMEOUT_S = 60.0

_PROBE = """
import importlib, json, sys
forbidden = json.loads(sys.argv[1])
for name in json.loads(sys.argv[2]):
    importlib.import_module(name)
loaded = sorted(
    f for f in forbidden if any(m == f or m.startswith(f + ".") for m in sys.modules)
)
print(json.dumps(loaded))
"""


def forbidden_after_import(modules: list[str], forbidden: tuple[str, ...]) -> list[str]:
    """Names in ``forbidden`` that a fresh interpreter has loaded after importing ``modules``."""
    result = subprocess.run(
        [sys.executable, "-c", _PROBE, json.dumps(list(forbidden)), json.dumps(modules)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=PROBE_TIMEOUT_S,
        check=False,
    )
    assert result.returncode == 0, f"importing {modules} failed:\n{result.stderr}"
    loaded: list[str] = json.loads(result.stdout.strip().splitlines()[-1])
    return loaded


def _present(name: str) -> bool:
    return importlib.util.find_spec(name) is not None


@pytest.mark.parametrize("module", PURE_MODULES)
def test_pure_module_imports_no_heavy_dependency(module: str) -> None:
    if not _present(module):
        assert module not in REQUIRED_MODULES, f"{module} is required but missing"
        pytest.skip(f"{module} not written yet")
    assert forbidden_after_import([module], FORBIDDEN_PACKAGES) == []


def test_all_pure_modules_together_import_no_heavy_dependency() -> None:
    present = [m for m in PURE_MODULES if _present(m)]
    assert set(present) >= REQUIRED_MODULES
    assert forbidden_after_import(present, FORBIDDEN_PACKAGES) == []


def test_probe_detects_a_forbidden_import() -> None:
    # guards against a probe that can never fail (e.g. checking the wrong interpreter)
    assert forbidden_after_import(["cv2"], FORBIDDEN_PACKAGES) == ["cv2"]
