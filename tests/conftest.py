"""Test-suite set-up shared by every test file: the hypothesis profiles.

``ci`` (the default, what ``make test`` runs): derandomized, so a run on a clean clone
repeats the previous one example for example, and no deadline (the machine is shared, and
wall time is the benchmarks' business, never a test's). ``long`` (``make test-long``):
random, ten times the examples, for the hunt that ``make test`` has no time for. A test that
sets ``max_examples`` itself keeps its number under ``ci`` and gets ten times it under
``long`` through :func:`examples`.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path
from types import ModuleType

from hypothesis import HealthCheck, settings

settings.register_profile("ci", derandomize=True, deadline=None, print_blob=True,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("long", derandomize=False, deadline=None, print_blob=True,
                          max_examples=1000, suppress_health_check=[HealthCheck.too_slow])
PROFILE = os.environ.get("HYPOTHESIS_PROFILE", "ci")
settings.load_profile(PROFILE)


def examples(ci_count: int) -> int:
    """The number of examples a test draws: ``ci_count`` under ``ci``, 10x under ``long``."""
    return ci_count * 10 if PROFILE == "long" else ci_count


def load_tool(name: str) -> ModuleType:
    """tools/<name>.py as a module (the tools are scripts, not part of the package)."""
    path = Path(__file__).resolve().parents[1] / "tools" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
