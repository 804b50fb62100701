"""The package's layers import one way (DESIGN.md §1):

    common -> datasets -> datagen -> models -> zoo -> eval -> cli

A module may import its own layer and the layers to its left, except that ``models`` and ``zoo``
never import ``datagen`` (loading a model must not load SAPIEN); no module imports another layer's
private (``_``-prefixed) name.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LAYER_DIRS = {"common": ROOT / "clutterbench" / "common", "datasets": ROOT / "datasets", "datagen": ROOT / "datagen",
              "models": ROOT / "models", "zoo": ROOT / "zoo", "eval": ROOT / "eval"}
ALLOWED = {
    "common": {"common"},
    "datasets": {"common", "datasets"},
    "datagen": {"common", "datasets", "datagen"},
    "models": {"common", "datasets", "models"},
    "zoo": {"common", "datasets", "models", "zoo"},
    "eval": {"common", "datasets", "datagen", "models", "zoo", "eval"},
    "cli": set(LAYER_DIRS) | {"cli"},
}


def _package_of(path: Path) -> tuple[str, list[str]]:
    """(layer, dotted package path below ``clutterbench``) of a source file."""
    for layer, d in LAYER_DIRS.items():
        if d in path.parents:
            rel = path.relative_to(d).with_suffix("").parts
            pkg = (["common"] if layer == "common" else [layer]) + list(rel[:-1])
            return layer, pkg
    return ("common" if path.name == "__init__.py" else "cli"), []  # clutterbench/__init__ holds only __version__


def _layer_of_module(parts: list[str]) -> str:
    """The layer of ``clutterbench.<parts>``: its first part, or the root package (common) / cli modules."""
    if not parts:
        return "common"
    return parts[0] if parts[0] in LAYER_DIRS else "cli"


def violations(source: str, path: Path) -> list[str]:
    """Every import in ``source`` (as if it were at ``path``) that breaks the layer rules."""
    layer, pkg = _package_of(path)
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg[: len(pkg) - (node.level - 1)] if node.level > 1 else list(pkg)
                if node.level - 1 > len(pkg):
                    out.append(f"{path.name}:{node.lineno}: relative import above the package")
                    continue
                target = base + (node.module.split(".") if node.module else [])
            elif node.module and node.module.split(".")[0] == "clutterbench":
                target = node.module.split(".")[1:]
            else:
                continue
            names = [a.name for a in node.names]
            # `from .. import models`: the names may be layers themselves; else the root package (__version__)
            target_layer = _layer_of_module(target) if target else (names[0] if names[0] in LAYER_DIRS else "common")
            if target_layer not in ALLOWED[layer]:
                out.append(f"{path.name}:{node.lineno}: {layer} imports {target_layer} ({'.'.join(target) or names})")
            if target_layer != layer:
                private = [n for n in names if n.startswith("_") and not n.startswith("__")]
                private += [p for p in target if p.startswith("_") and not p.startswith("__")]
                if private:
                    out.append(f"{path.name}:{node.lineno}: {layer} imports the private {private} of {target_layer}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                parts = a.name.split(".")
                if parts[0] == "clutterbench" and _layer_of_module(parts[1:]) not in ALLOWED[layer]:
                    out.append(f"{path.name}:{node.lineno}: {layer} imports {a.name}")
    return out


def _sources():
    files = [p for d in LAYER_DIRS.values() for p in d.rglob("*.py")]
    return files + sorted((ROOT / "clutterbench").glob("*.py"))


def test_every_import_follows_the_layers():
    found = [v for p in _sources() for v in violations(p.read_text(), p)]
    assert not found, "imports against the layer order:\n" + "\n".join(found)


@pytest.mark.parametrize("where, source, expected", [
    (LAYER_DIRS["models"] / "x.py", "from ..datagen.probe import sweep\n", "models imports datagen"),
    (LAYER_DIRS["datasets"] / "x.py", "def f():\n    from ..eval.stats import paired\n", "datasets imports eval"),
    (LAYER_DIRS["zoo"] / "x.py", "from ..datasets.store import _Source\n", "private ['_Source'] of datasets"),
    (LAYER_DIRS["common"] / "x.py", "import clutterbench.models\n", "common imports clutterbench.models"),
    (ROOT / "clutterbench" / "cli.py", "from .datasets.store import _file_ok\n", "private ['_file_ok'] of datasets"),
])
def test_the_check_catches_a_back_edge(where, source, expected):
    found = violations(source, where)
    assert any(expected in v for v in found), found
    assert violations("from ..datasets.reader import read_samples\n", LAYER_DIRS["zoo"] / "x.py") == []


def test_loading_a_model_does_not_load_sapien():
    code = ("import sys, clutterbench.models, clutterbench.zoo.checkpoint, clutterbench.zoo.train, clutterbench.zoo.tasks, "
            "clutterbench.zoo.hub; print(sorted(m for m in ('sapien', 'clutterbench.datagen') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "[]", f"importing the model zoo imported {out}"
