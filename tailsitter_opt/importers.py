"""Deprecated module path: ULog import is ``tailsitter_opt.io.ulog``, bench logs ``tailsitter_opt.io.bench_log``,
the bench diagnosis ``tailsitter_opt.diagnosis.bench`` (kept for one release)."""
from __future__ import annotations

import warnings

from tailsitter_opt.diagnosis.bench import BENCH_CANDIDATES, diagnose_bench  # noqa: F401
from tailsitter_opt.io.bench_log import BenchLog, read_bench_log  # noqa: F401
from tailsitter_opt.io.ulog import MC_TO_PKG, read_ulog  # noqa: F401

warnings.warn("tailsitter_opt.importers is deprecated; import from tailsitter_opt.io.ulog, "
              "tailsitter_opt.io.bench_log or tailsitter_opt.diagnosis.bench", DeprecationWarning, stacklevel=2)
