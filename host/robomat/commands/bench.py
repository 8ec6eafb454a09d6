"""``robomat bench <name>``: the benchmarks of :mod:`robomat.bench`, discovered by module.

Each bench module (see :mod:`robomat.bench` for the contract) becomes one sub-command with
the common options ``--out``, ``--quick``, ``--trials``, ``--seed`` plus its own.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from .. import bench
from .. import validate as v
from ..bench import common
from ..reference import configurations

CONFIG_OPTIONS = ("--config", "--configs")


#: Fields of one trial of scaling.json that merging reads (robomat.bench.scaling.summarise).
TRIAL_NUMBERS = ("elapsed_s", "iterations", "local_solves", "position_error_m",
                 "orientation_error_rad", "messages", "bytes")
TRIAL_OPTIONAL_NUMBERS = ("local_solves_per_node_per_sweep", "time_per_iteration_s",
                          "tail_rate")


def scaling_results_file(text: str) -> Path:
    """argparse type of ``bench scaling --merge``: an earlier scaling.json, checked whole
    here so that a wrong file is refused before the benchmark runs, not after."""
    import json

    path = v.input_file(text)

    def bad(where: str, must: str) -> argparse.ArgumentTypeError:
        return argparse.ArgumentTypeError(f"{text!r}: {where} must be {must} (not a "
                                          f"scaling.json of `robomat bench scaling`)")

    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError, RecursionError) as exc:
        raise argparse.ArgumentTypeError(f"{text!r}: cannot read it as JSON: {exc}") from None
    if not isinstance(data, dict):
        raise bad("the top level", "an object")
    if not isinstance(data.get("parameters"), dict):
        raise bad("parameters", "an object")
    trials = data.get("trials", [])
    if not isinstance(trials, list):
        raise bad("trials", "a list")

    def number(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)

    for i, trial in enumerate(trials):
        if not isinstance(trial, dict):
            raise bad(f"trials[{i}]", "an object")
        if not (isinstance(trial.get("n"), int) and not isinstance(trial.get("n"), bool)
                and trial["n"] >= 1):
            raise bad(f"trials[{i}].n", "an integer >= 1")
        for key in ("method", "status"):
            if not isinstance(trial.get(key), str):
                raise bad(f"trials[{i}].{key}", "a string")
        if not isinstance(trial.get("converged"), bool):
            raise bad(f"trials[{i}].converged", "true or false")
        for key in TRIAL_NUMBERS:
            if not number(trial.get(key)):
                raise bad(f"trials[{i}].{key}", "a finite number")
        for key in TRIAL_OPTIONAL_NUMBERS:
            if trial.get(key) is not None and not number(trial[key]):
                raise bad(f"trials[{i}].{key}", "a finite number or null")
    return path


def _methods(allowed: tuple[str, ...]) -> Callable[[str], str]:
    """--methods words: names of ``allowed``, also comma-separated (``a,b``)."""
    def convert(text: str) -> str:
        for item in text.replace(",", " ").split() or [text]:
            if item not in allowed:
                raise argparse.ArgumentTypeError(f"{item!r} must be one of {', '.join(allowed)}")
        return text
    convert.__name__ = "methods"
    return convert


#: The range of every bench option, applied to whichever bench declares it, so the bench
#: modules keep declaring their options and this one place refuses bad values before a
#: bench starts. Sizes stop where the README's measurements do (10,000 elements for the
#: scaling bench, whose distributed method takes 37 s there; 1,000 for a quality beam,
#: where each of hundreds of trials is a whole solve; 200 for the sim bench's shape
#: change, as for `robomat sim`).
OPTION_TYPES: dict[str, Callable[[str], Any]] = {
    "--out": v.output_dir,
    "--trials": v.int_in(1, 1000),
    "--seed": v.int_in(0, v.SEED_MAX),
    "--nodes": v.int_in(1, 1000),
    "--sizes": v.int_in(1, 10_000),
    "--shape-nodes": v.int_in(1, 200),
    "--generic-max-n": v.int_in(1, 1000),
    "--window": v.int_in(1, 10),
    "--length": v.float_in(0.0, v.LENGTH_MAX_M, lo_open=True, hi_open=True, unit="m"),
    "--twist-range": v.float_in(0.0, math.pi, unit="rad"),
    "--budget-s": v.float_in(0.0, v.TIMEOUT_MAX_S, lo_open=True, unit="s"),
    "--merge": scaling_results_file,
}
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
