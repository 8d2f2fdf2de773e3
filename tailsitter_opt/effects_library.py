"""Deprecated module path: use ``tailsitter_opt.model.effects_library`` (kept for one release)."""
from tailsitter_opt._shim import alias

alias(__name__, "tailsitter_opt.model.effects_library")
