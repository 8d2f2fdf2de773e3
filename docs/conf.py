"""Sphinx configuration of the tailsitter_opt documentation.

Build: ``python -m sphinx -W --keep-going -b html docs docs/_build/html``. The notebooks are rendered
with the outputs committed in ``notebooks/`` (``python scripts/execute_notebooks.py`` refreshes them);
the build never executes them.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("MPLBACKEND", "Agg")

import tailsitter_opt  # noqa: E402

project = "tailsitter_opt"
author = "the tailsitter_opt developers"
copyright = "2026, the tailsitter_opt developers"
release = tailsitter_opt.__version__
version = release

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "numpydoc",
    "myst_nb",
]

source_suffix = {".rst": "restructuredtext", ".md": "myst-nb", ".ipynb": "myst-nb"}
exclude_patterns = ["_build", "**.ipynb_checkpoints", "Thumbs.db", ".DS_Store"]

# API reference: one page per module, from the docstrings (numpydoc); the pages are written by
# _write_api_pages below (autosummary's own recursion would take a module for the function of the
# same name that its package re-exports, e.g. tailsitter_opt.campaign.montecarlo).
autosummary_generate = False
autodoc_default_options = {"undoc-members": False, "show-inheritance": False}
autodoc_typehints = "none"
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
numpydoc_validation_checks: set[str] = set()

# The docstrings write absolute values as plain text (|alpha|, |lambda|); to reStructuredText
# these are substitutions, so each one is defined as its own text.
_PLAIN_BARS = ["alpha", "lambda", "u", "y", "v_ki w_ik"]
rst_prolog = "\n".join(f".. |{name}| replace:: \\|{name}\\|" for name in _PLAIN_BARS) + "\n"

# Notebooks: rendered with their committed outputs, never executed by the build.
nb_execution_mode = "off"
nb_merge_streams = True
myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist"]
myst_heading_anchors = 3

html_theme = "pydata_sphinx_theme"
html_title = f"tailsitter_opt {release}"
html_static_path = ["_static"]
html_theme_options = {
    "navigation_with_keys": False,
    "show_toc_level": 2,
}
html_show_sourcelink = False
# the guide's pages are each a top-level section: no empty section navigation beside them
html_sidebars = {"index": [], "getting_started": [], "gallery": [], "changelog": [], "guide/*": []}


def _write_toplevel_page() -> None:
    """``api/toplevel.rst``: the names of ``tailsitter_opt.__all__``, each linked to where it is documented."""
    rows = []
    for name in tailsitter_opt.__all__:
        obj = getattr(tailsitter_opt, name)
        if isinstance(obj, type(tailsitter_opt)):
            target, role = obj.__name__, "mod"
        else:
            target, role = f"{obj.__module__}.{obj.__qualname__}", "obj"
        summary = (obj.__doc__ or "").strip().split("\n\n")[0].replace("\n", " ")
        rows.append(f"   * - :py:{role}:`tso.{name} <{target}>`\n     - {summary}")
    text = ("Top level\n=========\n\n``import tailsitter_opt as tso`` gives these names (each imported on first use,\n"
            "so that ``import tailsitter_opt`` loads neither numpy nor CasADi).\n\n"
            ".. list-table::\n   :header-rows: 1\n   :widths: 30 70\n\n   * - name\n     - what it is\n"
            + "\n".join(rows) + "\n")
    page = Path(__file__).with_name("api") / "toplevel.rst"
    if not page.is_file() or page.read_text() != text:
        page.write_text(text)


API_PACKAGES = ["campaign", "diagnosis", "transition", "sim", "analysis", "plots", "io", "model"]


def _public_members(module) -> tuple[list[str], list[str]]:
    """The classes and functions ``module`` defines (its ``__all__`` when it has one)."""
    import inspect

    names = getattr(module, "__all__", None) or [n for n in vars(module) if not n.startswith("_")]
    classes, functions = [], []
    for name in names:
        obj = getattr(module, name, None)
        if getattr(obj, "__module__", None) != module.__name__:
            continue
        if inspect.isclass(obj):
            classes.append(name)
        elif inspect.isfunction(obj):
            functions.append(name)
    return classes, functions


def _write_api_pages() -> None:
    """``api/generated/<module>.rst`` for every public module of the subpackages in API_PACKAGES."""
    import importlib
    import pkgutil

    out = Path(__file__).with_name("api") / "generated"
    out.mkdir(exist_ok=True)
    pages = {}
    for pkg_name in API_PACKAGES:
        full = f"tailsitter_opt.{pkg_name}"
        pkg = importlib.import_module(full)
        mods = [f"{full}.{m.name}" for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_")]
        pages[full] = (f"{full}\n{'=' * len(full)}\n\n.. automodule:: {full}\n\n.. rubric:: Modules\n\n"
                       ".. toctree::\n   :maxdepth: 1\n\n" + "".join(f"   {m}\n" for m in mods))
        for mod_name in mods:
            mod = importlib.import_module(mod_name)
            classes, functions = _public_members(mod)
            text = f"{mod_name}\n{'=' * len(mod_name)}\n\n.. automodule:: {mod_name}\n   :members:\n"
            if classes or functions:
                text += ("\n.. rubric:: Contents\n\n.. autosummary::\n   :nosignatures:\n\n"
                         + "".join(f"   {n}\n" for n in classes + functions))
            pages[mod_name] = text
    for name, text in pages.items():
        page = out / f"{name}.rst"
        if not page.is_file() or page.read_text() != text:
            page.write_text(text)


def _write_cli_reference() -> None:
    """``guide/cli_reference.rst``: the ``--help`` of ``tailsitter-opt`` and of each of its commands."""
    import argparse

    from tailsitter_opt.cli import build_parser

    os.environ["COLUMNS"] = "100"  # argparse wraps to the terminal width: fixed, so the page is reproducible
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))

    def block(text):
        return "::\n\n" + "".join(f"   {line}\n" if line else "\n" for line in text.splitlines()) + "\n"

    text = ("CLI reference\n=============\n\nThe ``--help`` of ``tailsitter-opt`` and of each command, as the "
            "installed version prints it.\n\n``tailsitter-opt``\n-------------------\n\n" + block(parser.format_help()))
    def commands(prefix, action):
        for name, cmd in action.choices.items():
            yield f"{prefix} {name}", cmd
            for a in cmd._actions:
                if isinstance(a, argparse._SubParsersAction):
                    yield from commands(f"{prefix} {name}", a)

    for name, cmd in commands("tailsitter-opt", sub):
        title = f"``{name}``"
        text += f"{title}\n{'-' * len(title)}\n\n" + block(cmd.format_help())
    page = Path(__file__).parent / "guide" / "cli_reference.rst"
    if not page.is_file() or page.read_text() != text:
        page.write_text(text)


_write_toplevel_page()
_write_api_pages()
_write_cli_reference()


def _canonical_name(target: str) -> str | None:
    """Where the object ``target`` names is documented: ``tailsitter_opt.trim`` ->
    ``tailsitter_opt.analysis.trim.trim`` (the top level and the subpackages re-export names)."""
    import importlib
    import types

    parts = target.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for attr in parts[i:]:
                obj = getattr(obj, attr)
        except AttributeError:
            return None
        break
    else:
        return None
    if isinstance(obj, types.ModuleType):
        name = obj.__name__
    elif hasattr(obj, "__module__") and hasattr(obj, "__qualname__"):
        name = f"{obj.__module__}.{obj.__qualname__}"
    else:
        return None
    return name if name != target else None


def _resolve_reexported(app, env, node, contnode):
    target = node.get("reftarget", "")
    if node.get("refdomain") != "py" or not target.startswith("tailsitter_opt."):
        return None
    canonical = _canonical_name(target)
    if canonical is None:
        return None
    return env.domains["py"].resolve_xref(env, node["refdoc"], app.builder, node["reftype"], canonical,
                                          node, contnode)


def setup(app):
    app.connect("missing-reference", _resolve_reexported)
