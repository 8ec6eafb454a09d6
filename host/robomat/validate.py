"""One validation layer per kind of input: command-line values, output paths, console words.

Every check here refuses with one line that names the option (or field), the value and the
allowed range or form, so the CLI can print it and exit 2 (1 stays "goal not reached").
The same checker serves every path that reads that kind of input: ``robomat ik --goal``
and the console's ``goal`` share :func:`goal_position_m`, ``sim --calibration`` and
``calib upload`` share :func:`robomat.hardware.calibration.load`, and so on.

* argparse converters (``type=``): :func:`int_in`, :func:`float_in`, :func:`node_at_time`,
  :func:`node_window`, :func:`output_file`, :func:`output_dir`, :func:`input_file`. They
  raise :class:`argparse.ArgumentTypeError`, which argparse prefixes with the option's name.
* :class:`ArgumentParser`: argparse whose errors are one line (no usage block), raised as
  :class:`UsageError` so that :func:`robomat.cli.main` returns 2 instead of exiting.
* plain checkers for values that are not argparse options (console words, values checked
  against another option such as ``--nodes``): :func:`check_int`, :func:`check_float`,
  :func:`check_node`, :func:`check_output_file`. They raise :class:`InputError`.
* :func:`atomic_write`, :func:`write_text`, :func:`savefig`: every output file is written to
  a temporary name beside it and renamed, so a failure leaves no half file.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, NoReturn

from .errors import InputError

#: The firmware's positions are Q16.16 metres on the wire: a goal beyond this saturates.
GOAL_POSITION_MAX_M = 32767.0
#: A rotation vector longer than a few turns is the same rotation as a shorter one; past
#: this it only loses precision (and 1e300 made the quaternion's norm overflow).
ROTVEC_MAX_RAD = 4 * math.pi
#: The firmware's element length range (IK_CONFIG's Q2.30 length: 0 < l < 2 m).
LENGTH_MAX_M = 2.0
SEED_MAX = 2**32 - 1
#: Waiting longer than an hour for one reply is a hang, not a timeout.
TIMEOUT_MAX_S = 3600.0
#: Node indices are u16 on the wire; 0xFFFE and 0xFFFF are the host and broadcast.
NODE_INDEX_MAX = 0xFFFD
IMAGE_SUFFIXES = (".png", ".pdf", ".svg")


class UsageError(InputError):
    """A command-line value argparse refused (``prog`` is the (sub)command's name)."""

    def __init__(self, prog: str, message: str) -> None:
        super().__init__(message)
        self.prog = prog


class ArgumentParser(argparse.ArgumentParser):
    """argparse with one-line errors: the refusal is the whole message (the usage block
    would bury it), and it is raised, not ``sys.exit``-ed, so ``main()`` returns 2 in
    process. Sub-parsers inherit the class (``add_subparsers`` uses ``type(self)``)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(self.prog, f"{message} (see {self.prog} --help)")


# ------------------------------------------------------------------ plain checkers


def _shown(value: Any) -> str:
    """``repr`` of a refused value, cut short: the refusal stays one readable line."""
    text = repr(value)
    return text if len(text) <= 60 else text[:48] + "..." + text[-8:]


def _num(x: float) -> str:
    return str(x) if isinstance(x, int) else f"{x:g}"


def _range_text(lo: float | None, hi: float | None, lo_open: bool = False,
                hi_open: bool = False) -> str:
    if lo is not None and hi is not None:
        if lo_open or hi_open:
            return (f"in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}"
                    f"{')' if hi_open else ']'}")
        return f"in {_num(lo)}..{_num(hi)}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {_num(hi)}"
    return "a finite number"


def check_int(what: str, value: Any, lo: int | None = None, hi: int | None = None,
              hint: str = "") -> int:
    """``value`` (an int, or a string of one) within ``lo..hi``; InputError naming ``what``."""
    tail = f" ({hint})" if hint else ""
    if isinstance(value, bool):
        raise InputError(f"{what} must be an integer, got {value!r}")
    if isinstance(value, str):
        try:
            value = int(value.strip(), 10)
        except ValueError:  # also digits beyond int()'s 4300
            limits = f" {_range_text(lo, hi)}" if lo is not None or hi is not None else ""
            raise InputError(f"{what} must be an integer{limits}, got {_shown(value)}{tail}") \
                from None
    if not isinstance(value, int):
        raise InputError(f"{what} must be an integer, got {_shown(value)}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        shown = str(value) if abs(value) < 10**30 else f"{value:.3e}"
        raise InputError(f"{what} must be {_range_text(lo, hi)}, got {shown}{tail}")
    return value


def check_float(what: str, value: Any, lo: float | None = None, hi: float | None = None, *,
                lo_open: bool = False, hi_open: bool = False, unit: str = "",
                hint: str = "") -> float:
    """A finite float within the bounds (open or closed); InputError naming ``what``."""
    tail = f" ({hint})" if hint else ""
    suffix = f" {unit}" if unit else ""
    allowed = _range_text(lo, hi, lo_open, hi_open)
    if isinstance(value, bool):
        raise InputError(f"{what} must be a number {allowed}{suffix}, got {value!r}")
    try:
        number = float(value.strip() if isinstance(value, str) else value)
    except (TypeError, ValueError, OverflowError):
        raise InputError(f"{what} must be a number {allowed}{suffix}, got {_shown(value)}"
                         f"{tail}") from None
    bad = (not math.isfinite(number)
           or (lo is not None and (number <= lo if lo_open else number < lo))
           or (hi is not None and (number >= hi if hi_open else number > hi)))
    if bad:
        shown = _shown(value) if isinstance(value, str) else repr(number)
        raise InputError(f"{what} must be {'finite, ' if lo is hi is None else ''}"
                         f"{allowed}{suffix}, got {shown}{tail}")
    return number


def check_node(what: str, index: int, n: int) -> int:
    """A node index of an ``n``-node beam."""
    return check_int(what, index, 0, n - 1, hint=f"the beam has {n} node{'s' if n != 1 else ''}")


def goal_position_m(what: str, values: Any) -> list[float]:
    """X Y Z of a goal tip position [m]: three finite numbers within the wire's range."""
    return [check_float(f"{what} {axis}".strip(), v, -GOAL_POSITION_MAX_M, GOAL_POSITION_MAX_M,
                        unit="m") for axis, v in zip("XYZ", values, strict=True)]


def rotvec_rad(what: str, values: Any) -> list[float]:
    """RX RY RZ of a goal orientation (rotation vector) [rad]."""
    return [check_float(f"{what} {axis}".strip(), v, -ROTVEC_MAX_RAD, ROTVEC_MAX_RAD, unit="rad",
                        hint="a rotation vector: longer ones are the same rotation")
            for axis, v in zip(("RX", "RY", "RZ"), values, strict=True)]


def _path_text(what: str, text: str | os.PathLike[str]) -> str:
    raw = os.fspath(text)
    if "\0" in raw:
        raise InputError(f"{what} {raw!r} must not contain a NUL character")
    return raw


def _nearest_existing(path: Path) -> Path:
    for parent in path.parents:
        if parent.exists():
            return parent
    return Path(".")


def check_output_file(what: str, text: str | os.PathLike[str],
                      suffixes: tuple[str, ...] | None = None) -> Path:
    """A file we may write: not a directory, not read-only, its folder is (or can be made)
    a writable directory, and its suffix one of ``suffixes`` if given. Missing folders
    are allowed (they are created when the file is written, as the defaults under
    ``build/`` need)."""
    raw = _path_text(what, text)
    if not raw or raw.endswith(("/", os.sep)):
        raise InputError(f"{what} {raw!r} must be a file name, not empty or a folder")
    path = Path(raw)
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise InputError(f"{what} {raw!r} must end in {', '.join(suffixes)}")
    if path.is_dir():
        raise InputError(f"{what} {raw!r} is a directory: give a file name in it")
    if path.exists() and not os.access(path, os.W_OK):
        raise InputError(f"{what} {raw!r} is not writable")
    parent = _nearest_existing(path)
    if not parent.is_dir():
        raise InputError(f"{what} {raw!r}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{what} {raw!r}: the folder {parent} is not writable")
    return path


def check_output_dir(what: str, text: str | os.PathLike[str]) -> Path:
    """A folder we may write files into (existing, or creatable)."""
    raw = _path_text(what, text)
    if not raw:
        raise InputError(f"{what} must be a folder, got ''")
    path = Path(raw)
    if path.exists() and not path.is_dir():
        raise InputError(f"{what} {raw!r} is not a folder")
    here = path if path.is_dir() else _nearest_existing(path)
    if not here.is_dir():
        raise InputError(f"{what} {raw!r}: {here} is not a directory")
    if not os.access(here, os.W_OK | os.X_OK):
        raise InputError(f"{what} {raw!r}: {here} is not writable")
    return path


def check_input_file(what: str, text: str | os.PathLike[str]) -> Path:
    """An existing, readable regular file."""
    raw = _path_text(what, text)
    path = Path(raw)
    if not raw or not path.exists():
        raise InputError(f"{what} {raw!r}: No such file")
    if path.is_dir():
        raise InputError(f"{what} {raw!r} is a directory, not a file")
    if not path.is_file():
        raise InputError(f"{what} {raw!r} is not a regular file")
    if not os.access(path, os.R_OK):
        raise InputError(f"{what} {raw!r} is not readable")
    return path


# ------------------------------------------------------------------ argparse converters


def _converter(name: str, check: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse ``type=`` from a checker that raises InputError with ``what`` = ''.

    argparse prefixes "argument --opt: ", so the message starts at "must be ..."."""

    def convert(text: str) -> Any:
        try:
            return check(text)
        except InputError as exc:
            raise argparse.ArgumentTypeError(str(exc).lstrip()) from None

    convert.__name__ = name
    return convert


def int_in(lo: int, hi: int, hint: str = "") -> Callable[[str], int]:
    """argparse type: an integer in ``lo..hi``."""
    return _converter("int_in", lambda t: check_int("", t, lo, hi, hint))


def float_in(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
             hi_open: bool = False, unit: str = "", hint: str = "") -> Callable[[str], float]:
    """argparse type: a finite float within the bounds (``lo_open``: ``> lo``)."""
    return _converter("float_in", lambda t: check_float("", t, lo, hi, lo_open=lo_open,
                                                        hi_open=hi_open, unit=unit, hint=hint))


def output_file(suffixes: tuple[str, ...] | None = None) -> Callable[[str], Path]:
    """argparse type: a file path we can write (see :func:`check_output_file`)."""
    return _converter("output_file", lambda t: check_output_file("path", t, suffixes))


def image_file() -> Callable[[str], Path]:
    """argparse type: a plot path (.png, .pdf or .svg) we can write."""
    return output_file(IMAGE_SUFFIXES)


output_dir = _converter("output_dir", lambda t: check_output_dir("folder", t))
input_file = _converter("input_file", lambda t: check_input_file("file", t))


def _node_at_time(text: str) -> tuple[int, float]:
    node, sep, at = text.partition("@")
    if not sep:
        raise InputError(f"{text!r} must be NODE@SECONDS, e.g. 3@1.0")
    index = check_int(f"{text!r}: NODE", node, 0, NODE_INDEX_MAX)
    time_s = check_float(f"{text!r}: SECONDS", at, 0.0, SIM_TIME_MAX_S, unit="s")
    return index, time_s


def _node_window(text: str) -> tuple[int, float, float]:
    node, sep, window = text.partition("@")
    start, sep2, end = window.partition(":")
    if not sep or not sep2:
        raise InputError(f"{text!r} must be NODE@FROM:TO (simulated seconds), e.g. 2@0:30")
    index = check_int(f"{text!r}: NODE", node, 0, NODE_INDEX_MAX)
    from_s = check_float(f"{text!r}: FROM", start, 0.0, SIM_TIME_MAX_S, unit="s")
    to_s = check_float(f"{text!r}: TO", end, 0.0, SIM_TIME_MAX_S, unit="s")
    if not from_s < to_s:
        raise InputError(f"{text!r} must have FROM < TO, got {from_s:g} >= {to_s:g}")
    return index, from_s, to_s


#: A fault drill later than a simulated day never happens in a run (a whole shape change
#: is under an hour simulated); and inf made the microsecond conversion overflow.
SIM_TIME_MAX_S = 86400.0
node_at_time = _converter("node_at_time", _node_at_time)
node_window = _converter("node_window", _node_window)


# ------------------------------------------------------------------ atomic output


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix, so matplotlib picks the
    format); on success it replaces ``path`` in one rename, on failure it is removed and
    ``path`` is untouched. Missing folders are created."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.",
                                    suffix=f".tmp{target.suffix}")
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        # mkstemp makes 0600; give the file the mode a plain open() would
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_text(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    with atomic_write(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def savefig(fig: Any, path: str | os.PathLike[str], **kwargs: Any) -> Path:
    """``fig.savefig`` to ``path`` atomically (format from the suffix, PNG if none)."""
    target = Path(path)
    fmt = target.suffix.lstrip(".").lower() or "png"
    with atomic_write(target) as tmp:
        fig.savefig(tmp, format=fmt, **kwargs)
    return target
