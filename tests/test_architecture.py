"""The package's layers: no module imports a module of a higher layer, no import cycles between
packages, no literal state slices outside the state layout, no ``matplotlib.use`` in library code."""
from __future__ import annotations

import ast
import re
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "tailsitter_opt"

#: lowest first; a module may import its own layer or lower ones
LAYERS = [
    {"_backend", "_jit", "_paths", "_cache"},
    {"model"},
    {"io"},
    {"plots"},
    {"analysis"},
    {"sim"},
    {"diagnosis", "transition"},
    {"campaign"},
    {"cli"},
]
RANK = {name: i for i, group in enumerate(LAYERS) for name in group}
SHIMS = {"__init__", "__main__"}


def _modules():
    for f in sorted(PKG.rglob("*.py")):
        rel = f.relative_to(PKG)
        top = rel.parts[0].removesuffix(".py")
        if len(rel.parts) == 1 and (top in SHIMS or top not in RANK):
            continue  # the public API and the entry point sit above the layers
        yield f, top


def _imported_tops(tree, f):
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("tailsitter_opt."):
                    yield a.name.split(".")[1], node.lineno
        elif isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            if node.level:
                base = list(f.relative_to(PKG).parts[:-1])
                base = base[:len(base) - (node.level - 1)]
                parts = base + (mod.split(".") if mod else [])
                if not parts:  # from . import x at the package root
                    parts = [a.name for a in node.names]
                yield parts[0], node.lineno
            elif mod.startswith("tailsitter_opt."):
                yield mod.split(".")[1], node.lineno
            elif mod == "tailsitter_opt":
                for a in node.names:
                    if a.name != "__version__":
                        yield (a.name if a.name in RANK else "__init__"), node.lineno


def test_no_module_imports_a_higher_layer():
    bad = []
    for f, top in _modules():
        tree = ast.parse(f.read_text())
        for imp, line in _imported_tops(tree, f):
            imp = imp.removesuffix(".py")
            if imp == "__init__":
                bad.append(f"{f.relative_to(PKG)}:{line} imports the package root (import the module itself)")
            elif imp in RANK and RANK[imp] > RANK[top]:
                bad.append(f"{f.relative_to(PKG)}:{line} ({top}) imports {imp}, a higher layer")
    assert not bad, "\n".join(bad)


def test_only_cli_imports_the_cli_and_argparse():
    bad = []
    for f, top in _modules():
        if top == "cli":
            continue
        src = f.read_text()
        if re.search(r"^\s*(import argparse|from tailsitter_opt\.cli|from tailsitter_opt import cli)", src, re.M):
            bad.append(str(f.relative_to(PKG)))
    assert not bad, f"modules outside cli/ importing argparse or the CLI: {bad}"


def test_no_matplotlib_use_in_library_code():
    bad = [str(f.relative_to(PKG)) for f in PKG.rglob("*.py") if "matplotlib.use(" in f.read_text()]
    assert not bad, f"matplotlib.use() switches a notebook user's backend: {bad}"


_SLICE = re.compile(r"\b[xX][A-Za-z0-9_]*\[(?:[^\]]*,\s*)?\d+\s*:\s*\d*\s*(?:\+[^\]]*)?\]")


def test_no_literal_state_slices_outside_the_layout():
    bad = []
    for f in PKG.rglob("*.py"):
        if f.name == "layout.py":
            continue
        for i, line in enumerate(f.read_text().splitlines(), 1):
            code = line.split("#", 1)[0]
            if _SLICE.search(code):
                bad.append(f"{f.relative_to(PKG)}:{i}: {code.strip()}")
    assert not bad, "\n".join(bad)
