"""Every name of the public API has a numpydoc docstring that documents each of its arguments."""
from __future__ import annotations

import inspect

import pytest

import tailsitter_opt as tso

numpydoc_validate = pytest.importorskip("numpydoc.validate")

#: numpydoc checks enforced: a docstring exists, every argument is documented, none is invented
CHECKS = {"GL08", "PR01", "PR02"}


def _public_objects():
    for name in tso.__all__:
        obj = getattr(tso, name)
        if inspect.ismodule(obj):
            for sub in getattr(obj, "__all__", []):
                yield f"tailsitter_opt.{name}.{sub}", getattr(obj, sub)
        else:
            yield f"tailsitter_opt.{name}", obj


def _errors(qualname, obj):
    if not (inspect.isfunction(obj) or inspect.isclass(obj)):
        return []
    res = numpydoc_validate.validate(f"{obj.__module__}.{obj.__qualname__}")
    return [f"{qualname}: {code} {msg}" for code, msg in res["errors"] if code in CHECKS]


def test_public_api_has_numpydoc_docstrings():
    errs = []
    for qualname, obj in _public_objects():
        errs += _errors(qualname, obj)
    assert not errs, f"{len(errs)} docstring problems:\n" + "\n".join(errs)
