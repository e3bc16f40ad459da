"""The pure modules of common import without the simulator, transport, vision or plotting stacks.

Each module is imported in a fresh interpreter (the test process itself has imported plenty),
which then reports which forbidden top-level packages ended up in ``sys.modules``.
Add new pure modules to PURE_MODULES; a listed module that does not exist fails the test.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

PURE_MODULES: tuple[str, ...] = (
    "zenoh_teleop.common.math.geometry",
    "zenoh_teleop.common.vision.camera",
    "zenoh_teleop.common.vision.observer",
    "zenoh_teleop.common.bilateral.control",
    "zenoh_teleop.common.bilateral.models",
    "zenoh_teleop.common.bilateral.messages",
    "zenoh_teleop.common.config",
    "zenoh_teleop.common.bilateral.stability",
    "zenoh_teleop.common.bilateral.safety",
    "zenoh_teleop.common.transport.security",
    "zenoh_teleop.common.vision.markers",
    "zenoh_teleop.common.bilateral.coupling",
    "zenoh_teleop.common.math.quaternion",
    "zenoh_teleop.common.transport.commands",
    "zenoh_teleop.common.arm.pose_ekf",
    "zenoh_teleop.common.arm.skeleton",
    "zenoh_teleop.common.arm.human",
    "zenoh_teleop.common.arm.ft_sensor",
    "zenoh_teleop.common.arm.trajectory",
    "zenoh_teleop.common.arm.impedance",
    "zenoh_teleop.common.arm.hybrid_control",
    "zenoh_teleop.common.arm.motion_control",
    "zenoh_teleop.common.arm.controller",
    "zenoh_teleop.common.arm.human_stream",
    "zenoh_teleop.common.bilateral.endpoint",
    "zenoh_teleop.netem.policy",
    "zenoh_teleop.netem.delay_line",
    "zenoh_teleop.netem.link_spec",
    "zenoh_teleop.common.math.checks",
    "zenoh_teleop.common.math.stats",
    "zenoh_teleop.common.config.grid",
    "zenoh_teleop.common.bilateral.seq_window",
    "zenoh_teleop.common.math.reservoir",
    "zenoh_teleop.common.config.input_limits",
    "zenoh_teleop.common.system.lifetime",
    "zenoh_teleop.common.system.disk",
    "zenoh_teleop.common.record.run_claim",
    "zenoh_teleop.common.bilateral.stability_theory",
    "zenoh_teleop.common.bilateral.theory_report",
    "zenoh_teleop.common.record.verdict",
)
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
    assert _present(module), f"{module} is listed as pure but does not exist"
    assert forbidden_after_import([module], FORBIDDEN_PACKAGES) == []


def test_all_pure_modules_together_import_no_heavy_dependency() -> None:
    assert forbidden_after_import(list(PURE_MODULES), FORBIDDEN_PACKAGES) == []


def test_probe_detects_a_forbidden_import() -> None:
    # guards against a probe that can never fail (e.g. checking the wrong interpreter)
    assert forbidden_after_import(["cv2"], FORBIDDEN_PACKAGES) == ["cv2"]
