"""``robomat console``: watch and command a beam (real or simulated) from a prompt or a script.

:class:`Console` turns one command line into a :class:`Result` (data for ``--json``, text
for people, or one error line); :class:`Shell` is the interactive prompt around it
(:mod:`cmd` with readline history and tab completion: the standard library does all of
it, so no dependency is added). Commands (``help`` lists them): ``status``, ``summary``, ``goal``,
``config``, ``temps [--watch]``, ``set``, ``calib upload|download``, ``clear-fault``,
``phase``, ``ping``, ``log FILE|off``, ``enum``, ``help``, ``quit``.

Errors never surface as tracebacks: a :class:`~robomat.errors.RobomatError` or a
``ValueError`` from a command becomes ``Result.error``, one line saying what failed and
where; a lost port also ends the session (``Result.fatal``). Every argument of a command is
checked by :mod:`robomat.validate` (the same checkers as the command line's options) before
anything is sent; such a refusal is ``Result.refused`` (exit status 2 with ``--cmd``, where
a command the beam refused or a goal not reached gives 1).
"""

from __future__ import annotations

from .console import CSV_FIELDS, DEFAULT_LENGTH_M, Console, Result
from .shell import HISTORY_FILE, Shell, report, run_commands

__all__ = ["CSV_FIELDS", "DEFAULT_LENGTH_M", "HISTORY_FILE", "Console", "Result", "Shell",
           "report", "run_commands"]
