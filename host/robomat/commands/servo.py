"""``robomat servo PORT ping|status|pull|release``: the RX-64 tendon servos from a shell.

Examples::

    robomat servo /dev/ttyUSB0 ping --ids 1 2          # or --ids all, --ids 1-10
    robomat servo /dev/ttyUSB0 status --ids 1 --json
    robomat servo /dev/ttyUSB0 pull --id 1 --tension 40
    robomat servo /dev/ttyUSB0 pull --id 2 --position 600
    robomat servo /dev/ttyUSB0 release --id 1

``--baud`` (default 57600, the RX-64 factory setting), ``--timeout`` and ``--json`` go
before or after the action. Errors are one line on stderr and a non-zero exit status
(2 from :mod:`robomat.cli`; 1 when a ping finds some of the asked ids missing).
"""

from __future__ import annotations

import argparse
import json
from typing import Any

from .. import validate as v
from ..errors import InputError
from ..hardware.dynamixel import (
    DEFAULT_BAUD_RATE,
    LOAD_MAX_RAW,
    MAX_ID,
    POSITION_MAX_TICKS,
    Rx64Bus,
    baud_register_value,
)
from ..hardware.tendon import (
    DEFAULT_SPOOL_RADIUS_M,
    DEFAULT_STALL_TORQUE_NM,
    DynamixelTendon,
    TendonConfig,
)

#: The RX-64's rates are 2,000,000 / (n + 1) for n = 0..254.
BAUD_MIN, BAUD_MAX = 7_843, 2_000_000
TIMEOUT_MAX_S = 60.0
SPEED_MAX_RAW = 1023
SPOOL_RADIUS_MAX_M = 0.1
STALL_TORQUE_MAX_NM = 20.0


def parse_ids(words: list[str]) -> list[int]:
    """``["1", "3-5"]`` -> [1, 3, 4, 5]; ``["all"]`` -> 0..253."""
    ids: list[int] = []
    for word in words:
        if word == "all":
            ids.extend(range(MAX_ID + 1))
            continue
        low, _, high = word.partition("-")
        try:
            first, last = int(low), int(high or low)
        except ValueError:
            raise InputError(f"--ids {word!r} must be an id, a range a-b or 'all' (ids "
                             f"0..{MAX_ID})") from None
        if not 0 <= first <= last <= MAX_ID:
            raise InputError(f"--ids {word} must be ids in 0..{MAX_ID} (a range a-b with "
                             f"a <= b)")
        ids.extend(range(first, last + 1))
    return list(dict.fromkeys(ids))


def _common(parser: argparse.ArgumentParser, suppress: bool) -> None:
    def default(value: Any) -> Any:
        return argparse.SUPPRESS if suppress else value
    parser.add_argument("--baud", type=v.int_in(BAUD_MIN, BAUD_MAX),
                        default=default(DEFAULT_BAUD_RATE),
                        help=f"bus baud rate, 2000000/(n+1) for n = 0..254 (default "
                             f"{DEFAULT_BAUD_RATE})")
    parser.add_argument("--timeout", type=v.float_in(0.0, TIMEOUT_MAX_S, lo_open=True, unit="s"),
                        default=default(0.05),
                        help=f"seconds to wait for one status packet, in (0, "
                             f"{TIMEOUT_MAX_S:g}] (default 0.05)")
    parser.add_argument("--json", action="store_true", default=default(False),
                        help="print machine-readable JSON")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("servo", help="Dynamixel RX-64 tendon servos",
                                   description=__doc__,
                                   formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("port", help="serial device or pseudo-terminal of the Dynamixel bus")
    _common(parser, suppress=False)
    actions = parser.add_subparsers(dest="action", metavar="ACTION", prog="robomat servo PORT")
    actions.required = True

    ping = actions.add_parser("ping", help="ping servo ids (one by one: no broadcast ping)")
    ping.add_argument("--ids", nargs="+", default=["1", "2"],
                      help="ids, ranges a-b or 'all' (default 1 2)")
    status = actions.add_parser("status", help="position, speed, load, limits, alarms")
    status.add_argument("--ids", nargs="+", default=["1", "2"])
    pull = actions.add_parser("pull", help="pull a tendon to a position, load or tension")
    servo_id = v.int_in(0, MAX_ID)
    pull.add_argument("--id", type=servo_id, required=True, dest="servo_id",
                      help=f"servo id, 0..{MAX_ID}")
    target = pull.add_mutually_exclusive_group(required=True)
    target.add_argument("--position", type=v.int_in(0, POSITION_MAX_TICKS),
                        help=f"goal position, ticks 0..{POSITION_MAX_TICKS}")
    target.add_argument("--load", type=v.float_in(1.0, LOAD_MAX_RAW),
                        help=f"target load, raw 1..{LOAD_MAX_RAW} of max torque")
    target.add_argument("--tension", type=v.float_in(0.0, None, lo_open=True, unit="N"),
                        help="target tension, N, up to what --max-load, --stall-torque and "
                             "--spool-radius allow")
    pull.add_argument("--pull-sign", type=int, choices=(1, -1), default=1,
                      help="+1 if winding the tendon increases the position")
    pull.add_argument("--max-load", type=v.int_in(1, LOAD_MAX_RAW), default=700,
                      help=f"load cap, raw 1..{LOAD_MAX_RAW} (default 700)")
    pull.add_argument("--speed", type=v.int_in(0, SPEED_MAX_RAW), default=200,
                      help=f"moving speed, raw 0..{SPEED_MAX_RAW} (0.111 rpm each)")
    pull.add_argument("--spool-radius",
                      type=v.float_in(0.0, SPOOL_RADIUS_MAX_M, lo_open=True, unit="m"),
                      default=DEFAULT_SPOOL_RADIUS_M,
                      help=f"spool radius, m, in (0, {SPOOL_RADIUS_MAX_M:g}] (default "
                           f"{DEFAULT_SPOOL_RADIUS_M})")
    pull.add_argument("--stall-torque",
                      type=v.float_in(0.0, STALL_TORQUE_MAX_NM, lo_open=True, unit="N*m"),
                      default=DEFAULT_STALL_TORQUE_NM,
                      help=f"stall torque, N*m, in (0, {STALL_TORQUE_MAX_NM:g}] (default "
                           f"{DEFAULT_STALL_TORQUE_NM})")
    pull.add_argument("--pull-timeout",
                      type=v.float_in(0.0, v.TIMEOUT_MAX_S, lo_open=True, unit="s"),
                      default=10.0, help="seconds to reach the target (default 10)")
    release = actions.add_parser("release", help="torque off: let the tendon go slack")
    release.add_argument("--id", type=servo_id, required=True, dest="servo_id",
                         help=f"servo id, 0..{MAX_ID}")
    for sub in (ping, status, pull, release):
        _common(sub, suppress=True)
    parser.set_defaults(func=run)


def _emit(args: argparse.Namespace, payload: dict[str, Any], lines: list[str]) -> None:
    if args.json:
        print(json.dumps(payload, sort_keys=True))
    else:
        for line in lines:
            print(line)


def check_args(args: argparse.Namespace) -> tuple[list[int], TendonConfig | None]:
    """Everything that can be refused before the port opens: (ids, pull's config)."""
    baud_register_value(args.baud)
    ids = parse_ids(args.ids) if args.action in ("ping", "status") else []
    config = None
    if args.action == "pull":
        config = TendonConfig(args.servo_id, pull_sign=args.pull_sign,
                              max_load_raw=args.max_load, speed_raw=args.speed,
                              spool_radius_m=args.spool_radius,
                              stall_torque_nm=args.stall_torque)
        if args.tension is not None and args.tension > config.max_tension_n:
            raise InputError(f"--tension must be in (0, {config.max_tension_n:.1f}] N with "
                             f"--max-load {args.max_load}, --stall-torque {args.stall_torque} "
                             f"and --spool-radius {args.spool_radius}, got {args.tension}")
    return ids, config


def run(args: argparse.Namespace) -> int:
    ids, config = check_args(args)
    with Rx64Bus(args.port, baud_rate=args.baud, timeout_s=args.timeout) as bus:
        base = {"port": args.port, "baud": args.baud, "action": args.action}
        if args.action == "ping":
            if len(ids) > 8:
                bus.retries = 0  # a scan: one try per id keeps 254 ids under ~15 s
            found = bus.scan(ids)
            missing = [i for i in ids if i not in found]
            lines = [f"id {i}: model {m}" + (" (RX-64)" if m == 64 else "")
                     for i, m in found.items()]
            if len(ids) <= 8:
                lines += [f"id {i}: no answer" for i in missing]
            elif not found:
                lines.append(f"no servo answered on ids {args.ids}")
            _emit(args, {**base, "found": {str(i): m for i, m in found.items()},
                         "missing": missing}, lines)
            return 0 if found and (len(ids) > 8 or not missing) else 1
        if args.action == "status":
            states = [bus.status(i) for i in ids]
            lines = [f"id {s.servo_id}: position {s.position_ticks} ticks "
                     f"({s.position_deg:.1f} deg), goal {s.goal_position_ticks}, speed "
                     f"{s.speed_rpm:+.1f} rpm, load {s.load_permille:+.0f} permille, torque "
                     f"{'on' if s.torque_enabled else 'off'} (limit {s.torque_limit_raw}), "
                     f"{s.voltage_v:.1f} V, {s.temperature_c} C"
                     + (f", ALARM: {'; '.join(s.errors)}" if s.errors else "")
                     for s in states]
            _emit(args, {**base, "servos": [s.as_dict() for s in states]}, lines)
            return 0
        if args.action == "pull":
            assert config is not None
            tendon = DynamixelTendon(bus, config)
            if args.position is not None:
                state = tendon.pull_to_position(args.position, args.pull_timeout)
            elif args.load is not None:
                state = tendon.pull_to_load(args.load, args.pull_timeout)
            else:
                state = tendon.pull_to_tension(args.tension, args.pull_timeout)
            _emit(args, {**base, "id": args.servo_id, **state.as_dict()},
                  [f"id {args.servo_id}: holding at {state.position_ticks} ticks, load "
                   f"{state.load_raw:.0f} raw, tension {state.tension_n:.1f} N"])
            return 0
        # release
        tendon = DynamixelTendon(bus, TendonConfig(args.servo_id))
        state = tendon.release()
        _emit(args, {**base, "id": args.servo_id, **state.as_dict()},
              [f"id {args.servo_id}: torque off at {state.position_ticks} ticks"])
        return 0
