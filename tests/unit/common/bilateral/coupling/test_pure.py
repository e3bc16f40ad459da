"""common.bilateral.coupling is pure: it imports without the simulator, transport, vision or
plotting."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

FORBIDDEN = ("pybullet", "zenoh", "cv2", "matplotlib")
REPO_ROOT = Path(__file__).resolve().parents[4]

_PROBE = """
import json, sys
import zenoh_teleop.common.bilateral.coupling
forbidden = json.loads(sys.argv[1])
print(json.dumps(sorted(f for f in forbidden if any(
    m == f or m.startswith(f + ".") for m in sys.modules))))
"""


def test_coupling_imports_without_heavy_stacks() -> None:
    result = subprocess.run(
        [sys.executable, "-c", _PROBE, json.dumps(FORBIDDEN)],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout.strip().splitlines()[-1]) == []
