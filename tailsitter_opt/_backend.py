"""The package's one numpy/CasADi dispatch, its one JSON conversion and its one cache helper.

Model code is written once and runs on floats, numpy arrays and CasADi symbols: it asks
:func:`is_casadi` (or takes the namespace :func:`ops`) instead of branching on types itself.
Every result's ``to_dict()`` goes through :func:`to_jsonable`, every in-process cache is a
:class:`BoundedCache` (least recently used entry evicted first), and every capability's options
are resolved by :func:`with_overrides` (a frozen settings object plus keyword overrides).
"""
from __future__ import annotations

import dataclasses
import math
from collections import OrderedDict
from pathlib import Path
from types import SimpleNamespace

import casadi as ca
import numpy as np

__all__ = ["is_casadi", "ops", "to_jsonable", "BoundedCache", "ReportView", "with_overrides"]

_CA_TYPES = (ca.SX, ca.MX, ca.DM)


def is_casadi(*xs) -> bool:
    """True if any argument is a CasADi SX, MX or DM."""
    return any(isinstance(x, _CA_TYPES) for x in xs)


_NP = SimpleNamespace(sin=np.sin, cos=np.cos, tan=np.tan, exp=np.exp, log=np.log, sqrt=np.sqrt,
                      atan2=np.arctan2, fabs=np.abs, fmin=np.minimum, fmax=np.maximum, tanh=np.tanh, log1p=np.log1p,
                      if_else=np.where, sign=np.sign, casadi=False)
_CA = SimpleNamespace(sin=ca.sin, cos=ca.cos, tan=ca.tan, exp=ca.exp, log=ca.log, sqrt=ca.sqrt,
                      atan2=ca.atan2, fabs=ca.fabs, fmin=ca.fmin, fmax=ca.fmax, tanh=ca.tanh, log1p=ca.log1p,
                      if_else=ca.if_else, sign=ca.sign, casadi=True)


def ops(*xs) -> SimpleNamespace:
    """The elementwise maths namespace for the arguments: CasADi's if any is CasADi, else numpy's.

    >>> float(ops(1.0).sqrt(4.0))
    2.0
    >>> ops(ca.SX.sym("a")).casadi
    True
    """
    return _CA if is_casadi(*xs) else _NP


def to_jsonable(o):
    """``o`` converted to strict JSON types, recursively.

    numpy arrays and scalars -> lists and Python numbers; NaN and infinities -> ``None``;
    dataclasses -> dicts; tuples and sets -> lists; paths -> strings; CasADi DM -> lists.

    >>> to_jsonable({"a": np.array([1.0, np.nan]), "b": (np.int64(2),)})
    {'a': [1.0, None], 'b': [2]}
    """
    if isinstance(o, dict):
        return {str(k): to_jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return to_jsonable(o.tolist())
    if isinstance(o, ca.DM):
        return to_jsonable(np.asarray(o).tolist())
    if isinstance(o, (bool, np.bool_)):
        return bool(o)
    if isinstance(o, (int, np.integer)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        f = float(o)
        return f if math.isfinite(f) else None
    if isinstance(o, complex):
        return [to_jsonable(o.real), to_jsonable(o.imag)]
    if isinstance(o, Path):
        return str(o)
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return to_jsonable({f.name: getattr(o, f.name) for f in dataclasses.fields(o)})
    if o is None or isinstance(o, str):
        return o
    if hasattr(o, "to_dict"):
        return to_jsonable(o.to_dict())
    return repr(o)


class BoundedCache:
    """A small in-process cache: at most ``maxsize`` entries, least recently used evicted first.

    >>> c = BoundedCache(2)
    >>> c.get_or_build("a", lambda: 1), c.get_or_build("b", lambda: 2), c.get_or_build("a", lambda: 9)
    (1, 2, 1)
    >>> _ = c.get_or_build("c", lambda: 3); "b" in c
    False
    """

    def __init__(self, maxsize: int = 16):
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize = int(maxsize)
        self._d: OrderedDict = OrderedDict()

    def __contains__(self, key) -> bool:
        return key in self._d

    def __len__(self) -> int:
        return len(self._d)

    def get_or_build(self, key, build):
        """The cached value of ``key``, or ``build()`` stored under it."""
        if key in self._d:
            self._d.move_to_end(key)
            return self._d[key]
        val = build()
        self._d[key] = val
        if len(self._d) > self.maxsize:
            self._d.popitem(last=False)
        return val

    def clear(self) -> None:
        """Drop every entry."""
        self._d.clear()


def with_overrides(cls, settings, overrides: dict, owner: str):
    """The options of a capability: ``settings`` (an instance of the frozen dataclass ``cls``, or
    None for its defaults) with the keyword ``overrides`` replacing its fields.

    A keyword given together with ``settings`` wins over the field
    (``dataclasses.replace(settings, **overrides)``, which re-runs the checks of ``cls``).

    Raises
    ------
    TypeError
        ``settings`` of another type, or an override that is not a field of ``cls`` (named, with
        the list of the valid ones).
    """
    if settings is None:
        settings = cls()
    elif not isinstance(settings, cls):
        raise TypeError(f"{owner}(): settings must be a {cls.__name__}, got {type(settings).__name__}")
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = [k for k in overrides if k not in names]
    if unknown:
        raise TypeError(f"{owner}() got an unexpected keyword argument {unknown[0]!r}; its options are the "
                        f"fields of {cls.__name__}: {', '.join(names)}")
    return dataclasses.replace(settings, **overrides) if overrides else settings


class ReportView:
    """Mixin of results that hold a JSON report in a field ``report`` (a dict).

    ``to_dict()`` is the report in strict JSON types; ``result[key]`` and ``key in result`` read it
    (the 0.1 dict interface of the bench diagnosis and the validation study).
    """

    def to_dict(self) -> dict:
        """The report in strict JSON types."""
        return to_jsonable(self.report)

    def __getitem__(self, key):
        return self.report[key]

    def __contains__(self, key):
        return key in self.report
