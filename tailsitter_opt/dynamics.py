"""Deprecated module path: use ``tailsitter_opt.model.dynamics`` (kept for one release)."""
from tailsitter_opt._shim import alias

alias(__name__, "tailsitter_opt.model.dynamics")
