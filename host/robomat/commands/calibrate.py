"""``robomat calibrate``: the paper's Figure 11 procedure on a simulated beam.

Each element is heated under a constant tendon load (500 g by default), curvature is
recorded against temperature for both bending directions, and per-element tables are built,
saved (JSON) and plotted. With ``--upload`` the tables then go to the simulated nodes over
the link (CALIB_BEGIN/POINTS/COMMIT), each node validating its table before using it.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from .. import validate as v
from ..errors import InputError
from ..hardware import calibration, calibstore
from ..hardware.tendon import TendonConfig
from ..sim import calibration as sim_calib
from ..sim.plant import BeamPlant, weight_tension_n

DEFAULT_OUT = Path("build/calibration.json")
#: 1,000 elements calibrate in 3 s wall (measured); the simulated beam stops there too
#: (``robomat sim --nodes``) and a calibration file holds at most that many.
MAX_NODES = calibration.MAX_ELEMENTS
#: --upload runs the simulated chain: 25 s at 200 nodes, over 5 minutes at 1,000.
MAX_UPLOAD_NODES = 200
#: The heaviest weight an RX-64 tendon holds: its load cap (700 of 1023 raw) times the
#: stall torque over the spool radius, in kilograms (about 37 kg with the defaults).
MAX_LOAD_KG = TendonConfig(1).max_tension_n / weight_tension_n(1.0)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="calibrate a simulated beam (curvature vs temperature)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--nodes", "-n", type=v.int_in(1, MAX_NODES), default=10,
                   help=f"number of elements, 1..{MAX_NODES:,}, with --upload "
                        f"1..{MAX_UPLOAD_NODES} (default 10)")
    p.add_argument("--seed", type=v.int_in(0, v.SEED_MAX), default=0,
                   help="seed of the simulated beam's manufacturing variation (default 0)")
    p.add_argument("--load-kg", type=v.float_in(0.0, round(MAX_LOAD_KG, 1), lo_open=True,
                                                unit="kg", hint="what an RX-64 tendon holds"),
                   default=0.5,
                   help=f"hanging weight on the tendon during calibration [kg], in (0, "
                        f"{MAX_LOAD_KG:.1f}] (default 0.5)")
    p.add_argument("--mode", choices=("all", "each"), default="all",
                   help="heat the whole beam at once (the paper) or one element at a time")
    p.add_argument("--out", type=v.output_file(), default=DEFAULT_OUT,
                   help=f"where to save the tables (default {DEFAULT_OUT})")
    p.add_argument("--plot", type=v.image_file(),
                   help="write the Figure 11-style plot here (.png, .pdf, .svg)")
    p.add_argument("--upload", action="store_true",
                   help="upload the tables to simulated nodes over the link, store them in "
                        "each node's flash, power the beam off and on and verify the tables "
                        "the nodes loaded")
    p.add_argument("--flash-dir", type=calibstore.flash_dir_arg, default=None, metavar="DIR",
                   help="with --upload: keep the nodes' flash here, one file per node "
                        "(robomat sim --flash-dir DIR then boots with these tables)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    v.check_output_file("--out", args.out)  # the default is not converted by argparse
    if args.flash_dir is not None and not args.upload:
        raise InputError("--flash-dir keeps the flash of the nodes --upload writes: add "
                         "--upload")
    if args.upload and args.nodes > MAX_UPLOAD_NODES:
        raise InputError(f"--nodes {args.nodes} with --upload must be in "
                           f"1..{MAX_UPLOAD_NODES} (the upload runs the simulated chain: 25 s "
                           f"at 200 nodes, minutes beyond); calibrate without --upload up to "
                           f"{MAX_NODES:,}")
    plant = BeamPlant(args.nodes, seed=args.seed)
    started = time.perf_counter()
    if not args.json:
        print(f"calibrating {args.nodes} simulated elements (seed {args.seed}, "
              f"{args.load_kg} kg load, mode {args.mode}) ...", file=sys.stderr)
    cal = sim_calib.calibrate(plant, sim_calib.CalibrationOptions(load_kg=args.load_kg),
                              mode=args.mode)
    wall_s = time.perf_counter() - started
    path = cal.save(args.out)
    plot = cal.plot(args.plot) if args.plot is not None else None
    uploaded = None
    if args.upload:
        from ..sim import shape

        uploaded = shape.upload_and_verify(cal, seed=args.seed, flash_dir=args.flash_dir)
    summary = {
        "nodes": args.nodes,
        "file": str(path),
        "plot": str(plot) if plot else None,
        "sim_time_s": cal.metadata.get("sim_time_s"),
        "wall_time_s": wall_s,
        "points_per_table": len(cal.table(0, "positive")),
        "max_kappa_positive_per_m": [max(k for _, k in cal.table(i, "positive"))
                                     for i in range(cal.n)],
        "max_kappa_negative_per_m": [min(k for _, k in cal.table(i, "negative"))
                                     for i in range(cal.n)],
        "uploaded": uploaded,
    }
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"calibrated {cal.n} elements in {summary['sim_time_s'] / 3600:.1f} h simulated "
              f"({wall_s:.1f} s wall); tables saved to {path}")
        if plot:
            print(f"plot written to {plot}")
        if uploaded is not None:
            print(f"uploaded to {uploaded['nodes']} nodes: {uploaded['accepted']} tables "
                  f"accepted, {uploaded['rejected']} rejected; stored by "
                  f"{uploaded['stored']} nodes, {uploaded['mismatched']} tables differ "
                  f"after a power cycle")
            if args.flash_dir is not None:
                print(f"the nodes' flash is in {args.flash_dir}")
    return 0 if uploaded is None or (uploaded["rejected"] == 0 and uploaded["mismatched"] == 0
                                     and uploaded["stored"] == uploaded["nodes"]) else 1
