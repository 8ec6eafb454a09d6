"""``robomat bench <name>``: the benchmarks of :mod:`robomat.bench`, discovered by module.

Each bench module (see :mod:`robomat.bench` for the contract) becomes one sub-command with
the common options ``--out``, ``--quick``, ``--trials``, ``--seed`` plus its own.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import Any

from .. import bench, configurations
from .. import validate as v
from ..bench import common

#: The range of every bench option, applied to whichever bench declares it, so the bench
#: modules keep declaring their options and this one place refuses bad values before a
#: bench starts. Sizes stop where the README's measurements do (10,000 elements for the
#: scaling bench, whose distributed method takes 37 s there; 1,000 for a quality or sim
#: beam, where each of hundreds of trials is a whole solve or simulation).
OPTION_TYPES: dict[str, Callable[[str], Any]] = {
    "--out": v.output_dir,
    "--trials": v.int_in(1, 1000),
    "--seed": v.int_in(0, v.SEED_MAX),
    "--nodes": v.int_in(1, 1000),
    "--sizes": v.int_in(1, 10_000),
    "--shape-nodes": v.int_in(1, 1000),
    "--generic-max-n": v.int_in(1, 1000),
    "--window": v.int_in(1, 10),
    "--length": v.float_in(0.0, v.LENGTH_MAX_M, lo_open=True, hi_open=True, unit="m"),
    "--twist-range": v.float_in(0.0, math.pi, unit="rad"),
    "--budget-s": v.float_in(0.0, v.TIMEOUT_MAX_S, lo_open=True, unit="s"),
    "--merge": v.input_file,
}
CONFIG_OPTIONS = ("--config", "--configs")


def _methods(allowed: tuple[str, ...]) -> Callable[[str], str]:
    """--methods words: names of ``allowed``, also comma-separated (``a,b``)."""
    def convert(text: str) -> str:
        for item in text.replace(",", " ").split() or [text]:
            if item not in allowed:
                raise argparse.ArgumentTypeError(f"{item!r} must be one of {', '.join(allowed)}")
        return text
    convert.__name__ = "methods"
    return convert


def constrain(parser: argparse.ArgumentParser, module: Any) -> None:
    """Give the options of a bench parser their ranges (:data:`OPTION_TYPES`)."""
    for action in parser._actions:  # argparse has no public way to reach its actions
        for option in action.option_strings:
            if option in OPTION_TYPES:
                action.type = OPTION_TYPES[option]
            elif option in CONFIG_OPTIONS:
                action.choices = list(configurations.load())
            elif option == "--methods" and hasattr(module, "METHODS"):
                action.type = _methods(tuple(module.METHODS))


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark (tables on stdout, JSON + PNG files)",
                       description="Run one of the benchmarks: progress on stderr, the table "
                                   "on stdout, JSON and PNG into --out.")
    benches = p.add_subparsers(dest="bench", metavar="BENCH")
    benches.required = True
    for name, module in bench.discover().items():
        bp = benches.add_parser(name, help=getattr(module, "HELP", None),
                                description=(module.__doc__ or "").strip() or None,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
        common.add_common_arguments(bp, name)
        module.register(bp)
        constrain(bp, module)
        bp.set_defaults(func=module.run)
