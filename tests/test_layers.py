"""The layer rule of docs/architecture.md: each package imports only the layers below it.

control ← model ← sim ← analysis ← presets ← mjcf ← experiments ← studies ← cli, with the
package root (``neckreflex``: version, shared helpers such as ``_numba`` and ``errors``) below
them all. Every ``import``/``from`` statement counts, including the ones inside functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "neckreflex"

LAYERS = ("control", "model", "sim", "analysis", "presets", "mjcf", "experiments", "studies", "cli")
ROOT = -1  # neckreflex/__init__.py and the root's shared helper modules (no package of their own)


def layer_of(module: str) -> int:
    """Layer index of a dotted module name inside neckreflex (ROOT for the shared root modules)."""
    parts = module.split(".")
    assert parts[0] == "neckreflex", module
    if len(parts) == 1:
        return ROOT
    top = parts[1]
    if top == "__main__" or top == "cli" or top.startswith("cli_"):
        return LAYERS.index("cli")
    if top in LAYERS:
        return LAYERS.index(top)
    return ROOT


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """(line, absolute module name) of every neckreflex import in ``source``."""
    out = []
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "neckreflex"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            if name.split(".")[0] != "neckreflex":
                continue
            if name == "neckreflex":  # `from neckreflex import x`: x may be a subpackage
                out += [(node.lineno, f"neckreflex.{a.name}") for a in node.names]
            else:
                out.append((node.lineno, name))
    return out


def violations(source: str, module: str, is_package: bool = False) -> list[str]:
    own = layer_of(module)
    bad = []
    for line, name in imported_modules(source, module, is_package):
        target = layer_of(name)
        if target > own:
            bad.append(f"{module}:{line} imports {name} "
                       f"({LAYERS[own] if own >= 0 else 'root'} -> {LAYERS[target]})")
    return bad


def test_no_import_goes_up_a_layer():
    files = sorted(SRC.rglob("*.py"))
    assert len(files) > 40  # the whole package was read
    bad = []
    for path in files:
        bad += violations(path.read_text(encoding="utf-8"), _module_name(path), path.name == "__init__.py")
    assert not bad, "imports against the layer rule:\n" + "\n".join(bad)


@pytest.mark.parametrize("source, module, expected", [
    ("from neckreflex.presets import load_preset\n", "neckreflex.model.plant", 1),      # model -> presets
    ("def f():\n    import neckreflex.experiments.runner\n", "neckreflex.sim.loop", 1),  # lazy import
    ("from ..mjcf import export\n", "neckreflex.model.plant", 1),                       # relative
    ("from neckreflex import cli\n", "neckreflex.control.config", 1),                   # root form
    ("from neckreflex.model.plant import Plant\n", "neckreflex.mjcf.export", 0),         # downwards
    ("from . import parts\n", "neckreflex.control.controller", 0),                      # same package
    ("import numpy as np\n", "neckreflex.control.controller", 0),                       # not ours
])
def test_the_checker_sees_an_upward_import(source, module, expected):
    assert len(violations(source, module)) == expected


def test_every_package_has_a_layer():
    packages = {p.name for p in SRC.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert packages <= set(LAYERS) | {"cli"}, packages - set(LAYERS)
