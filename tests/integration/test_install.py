"""The installed package: one ``zenoh_teleop`` namespace, nothing a user's folder can shadow.

The wheel is built from the repository (setuptools from the registry, as ``pip install .``
does), installed without dependencies into a fresh venv that borrows this environment's
dependencies through a path file (its editable install is not visible there), and run from a
folder that holds packages named ``common`` and ``master`` of its own, also on PYTHONPATH.
"""

from __future__ import annotations

import os
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from zenoh_teleop.common.config.errors import ExitCode

# a short run finishes undetermined (too short to judge its stability): exit 5, not 0
FINISHED = (ExitCode.OK, ExitCode.UNDETERMINED)

REPO = Path(__file__).resolve().parents[2]
BUILD_TIMEOUT_S = 240.0
RUN_TIMEOUT_S = 120.0
SHADOW = 'raise ImportError("the user\'s own {name} package was imported")\n'

pytestmark = [pytest.mark.integration, pytest.mark.timeout(420)]


def _run(cmd: list[str], timeout_s: float, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s, **kw)  # type: ignore[call-overload,no-any-return]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    out = tmp_path_factory.mktemp("wheel")
    build = _run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(out), str(REPO)],
        BUILD_TIMEOUT_S,
    )
    assert build.returncode == 0, build.stdout[-3000:] + build.stderr[-3000:]
    (path,) = out.glob("zenoh_teleop-*.whl")
    return path, build.stdout + build.stderr


@pytest.fixture(scope="module")
def venv(tmp_path_factory: pytest.TempPathFactory, wheel: tuple[Path, str]) -> Path:
    root = tmp_path_factory.mktemp("venv")
    made = _run([sys.executable, "-m", "venv", str(root)], BUILD_TIMEOUT_S)
    assert made.returncode == 0, made.stderr
    python = root / "bin" / "python"
    site = _run(
        [str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], 30.0
    ).stdout.strip()
    # this environment's dependencies, without its .pth files (the editable finder)
    (Path(site) / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    installed = _run(
        [str(python), "-m", "pip", "install", "-q", "--no-deps", str(wheel[0])], BUILD_TIMEOUT_S
    )
    assert installed.returncode == 0, installed.stderr
    return root


def test_the_wheel_holds_only_the_namespace_and_builds_without_warnings(
    wheel: tuple[Path, str],
) -> None:
    path, log = wheel
    tops = {name.split("/")[0] for name in zipfile.ZipFile(path).namelist()}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"zenoh_teleop"}
    names = zipfile.ZipFile(path).namelist()
    assert "zenoh_teleop/common/config/scenarios/paper-experiment.toml" in names
    assert "Deprecat" not in log and "is not in `packages`" not in log, log[-3000:]


def test_imports_only_under_the_namespace(venv: Path) -> None:
    python = str(venv / "bin" / "python")
    ok = _run([python, "-c", "import zenoh_teleop.common.app.cli"], 60.0, cwd="/")
    assert ok.returncode == 0, ok.stderr
    for generic in ("common", "master", "slave", "netem"):
        gone = _run([python, "-c", f"import {generic}"], 60.0, cwd="/")
        assert gone.returncode != 0 and "ModuleNotFoundError" in gone.stderr, generic


def _shadow_packages(folder: Path, names: tuple[str, ...]) -> Path:
    for name in names:
        (folder / name).mkdir(parents=True)
        (folder / name / "__init__.py").write_text(SHADOW.format(name=name))
        (folder / name / "cli.py").write_text(SHADOW.format(name=name))
    return folder


def test_teleop_run_beside_and_under_shadowing_packages(venv: Path, tmp_path: Path) -> None:
    """The current folder holds ``common``, ``master`` and even ``zenoh_teleop`` packages (the
    children start with ``-P``), and PYTHONPATH a folder with ``common`` and ``master``."""
    work = _shadow_packages(tmp_path / "work", ("common", "master", "zenoh_teleop"))
    lib = _shadow_packages(tmp_path / "lib", ("common", "master"))
    env = {**os.environ, "PYTHONPATH": str(lib)}
    listing = _run([str(venv / "bin" / "teleop"), "scenarios"], 60.0, cwd=work, env=env)
    assert listing.returncode == 0 and "paper-experiment" in listing.stdout, listing.stderr
    run = _run(
        [
            str(venv / "bin" / "teleop"),
            "run",
            "paper-contact",
            "--duration",
            "3",
            "--quiet",
            "--out",
            str(tmp_path / "run"),
        ],
        RUN_TIMEOUT_S,
        cwd=work,
        env=env,
    )
    assert run.returncode in FINISHED, run.stderr[-3000:]
    assert (tmp_path / "run" / "summary.json").is_file()
