"""The layer rule of the README's design section, checked on every module's imports.

The README's table (between ``<!-- layers:begin -->`` and ``<!-- layers:end -->``) names, per
package, the packages it may import and the heavy libraries it may use. Every ``import`` of
every module under common/, master/, slave/ and netem/ is read from its syntax tree, lazy
imports inside functions and ``TYPE_CHECKING`` blocks included.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
TOP_PACKAGES = ("common", "master", "slave", "netem")
HEAVY = frozenset({"pybullet", "zenoh", "cv2", "matplotlib", "foxglove"})
NAMESPACE = "zenoh_teleop"


@dataclass(frozen=True)
class Layer:
    package: str  # e.g. "common.math" or "master"
    may_import: frozenset[str]
    heavy: frozenset[str]


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def _names(cell: str) -> frozenset[str]:
    return frozenset(re.findall(r"`([^`]+)`", cell))


def read_layer_table(readme: str) -> dict[str, Layer]:
    """The README's layer table: package -> what it may import (``every package above`` =
    all packages listed before it)."""
    block = readme.split("<!-- layers:begin -->")[1].split("<!-- layers:end -->")[0]
    rows = [line for line in block.strip().splitlines()[2:] if line.startswith("|")]
    table: dict[str, Layer] = {}
    for row in rows:
        package_cell, _holds, imports_cell, heavy_cell = _cells(row)
        (package,) = _names(package_cell)
        may = frozenset(table) if "every package above" in imports_cell else _names(imports_cell)
        heavy = frozenset(h.strip() for h in heavy_cell.split(",") if h.strip() not in ("", "–"))
        table[package] = Layer(package, may, heavy)
    return table


def package_of(module: str) -> str | None:
    """The table's package of a ``zenoh_teleop.…`` module name (None for other modules)."""
    parts = module.split(".")
    if parts[0] != NAMESPACE or len(parts) < 2:
        return None
    if parts[1] == "common":
        return "common" if len(parts) == 2 else f"common.{parts[2]}"
    return parts[1]


def imported_modules(source: str, module_level_only: bool = False) -> Iterator[str]:
    """Absolute module names a source imports (``from a import b`` yields ``a`` and ``a.b``)."""
    tree = ast.parse(source)
    nodes = tree.body if module_level_only else list(ast.walk(tree))
    for node in nodes:
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            yield node.module
            yield from (f"{node.module}.{alias.name}" for alias in node.names)


def violations(module: str, source: str, table: Mapping[str, Layer]) -> list[str]:
    """Every import of ``module`` that its layer does not allow."""
    own = package_of(module)
    if own == "common":  # the namespace's own __init__: imports nothing
        table = {**table, "common": Layer("common", frozenset(), frozenset())}
    if own is None or own not in table:
        return [f"{module}: its package {own!r} has no row in the layer table"]
    layer = table[own]
    found = []
    for name in imported_modules(source):
        target = package_of(name)
        if name.split(".")[0] in HEAVY and name.split(".")[0] not in layer.heavy:
            found.append(f"{module} uses {name.split('.')[0]} (not in {own}'s heavy libraries)")
        elif target is not None and target not in {own, "common", *layer.may_import}:
            found.append(f"{module} imports {name} ({target} is not below {own})")
    return sorted(set(found))


def repo_modules() -> dict[str, Path]:
    """Module name -> file of every module in the four packages."""
    modules = {}
    for top in TOP_PACKAGES:
        for path in sorted((REPO / top).rglob("*.py")):
            parts = path.relative_to(REPO).with_suffix("").parts
            if parts[-1] == "__init__":
                parts = parts[:-1]
            modules[".".join((NAMESPACE, *parts))] = path
    return modules


@pytest.fixture(scope="module")
def table() -> dict[str, Layer]:
    return read_layer_table((REPO / "README.md").read_text())


def test_table_names_every_package_and_only_packages_that_exist(table: dict[str, Layer]) -> None:
    found = {package_of(m) for m in repo_modules()} - {"common"}
    assert found == set(table)
    for layer in table.values():
        assert layer.may_import <= set(table), layer


def test_table_has_no_cycle(table: dict[str, Layer]) -> None:
    """Each package imports only packages listed before it: a topological order."""
    seen: set[str] = set()
    for package, layer in table.items():
        assert layer.may_import <= seen, f"{package} may import one listed after it"
        seen.add(package)


def test_every_import_of_every_module_respects_the_layers(table: dict[str, Layer]) -> None:
    problems = [
        v
        for module, path in repo_modules().items()
        for v in violations(module, path.read_text(), table)
    ]
    assert problems == []


def test_no_module_level_import_cycle() -> None:
    modules = repo_modules()
    graph = {
        m: {n for n in imported_modules(p.read_text(), module_level_only=True) if n in modules}
        for m, p in modules.items()
    }
    state: dict[str, int] = {}  # 1 = on the current path, 2 = done

    def visit(m: str, path: list[str]) -> list[str] | None:
        state[m] = 1
        for n in sorted(graph[m]):
            if n == m or n.startswith(m + "."):  # a package importing its own submodule
                continue
            if state.get(n) == 1:
                return [*path, m, n]
            if n not in state and (cycle := visit(n, [*path, m])):
                return cycle
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            assert (cycle := visit(m, [])) is None, " -> ".join(cycle or [])


def test_an_upward_import_is_caught(table: dict[str, Layer]) -> None:
    """A synthetic pure module that reaches up (into the runtime, the app, pybullet) fails."""
    source = (
        "import numpy as np\n"
        "from zenoh_teleop.common.math.geometry import se3_exp\n"
        "def late():\n"
        "    from zenoh_teleop.common.runtime.lockstep import run_lockstep\n"
        "    import pybullet\n"
        "from zenoh_teleop.master import node\n"
    )
    found = violations("zenoh_teleop.common.bilateral.synthetic", source, table)
    assert any("common.runtime" in v for v in found)
    assert any("uses pybullet" in v for v in found)
    assert any("zenoh_teleop.master" in v for v in found)
    assert violations("zenoh_teleop.common.app.synthetic", source, table) == [
        "zenoh_teleop.common.app.synthetic uses pybullet (not in common.app's heavy libraries)"
    ]


def test_every_package_folder_is_installed() -> None:
    """pyproject's package list holds every folder with an ``__init__.py`` (and nothing else)."""
    import tomllib

    listed = set(
        tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    folders = {
        ".".join((NAMESPACE, *init.parent.relative_to(REPO).parts))
        for top in TOP_PACKAGES
        for init in (REPO / top).rglob("__init__.py")
    }
    assert listed == folders
