"""robomat sim --engine image|host [--firmware PATH]: the JSON says which engine ran and
the image's build id, the IK equals the host engine's, conflicts are one InputError line
(the CLI turns those into status 2)."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import pytest

from robomat.errors import InputError
from robomat.reference import configurations
from robomat.sim import Chain, solve
from robomat.sim.image import cached_image, ensure_firmware
from robomat.sim.image import cli as image_cli


def run_cli(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "robomat", "sim", *args],
                          capture_output=True, text=True, timeout=300)


def test_image_and_host_engines_give_the_same_ik_and_say_which_ran():
    elf = ensure_firmware()
    image = run_cli("--engine", "image", "--firmware", str(elf), "--nodes", "3", "--config",
                    "c", "--ik-only", "--json")
    assert image.returncode == 0, image.stderr
    a = json.loads(image.stdout)
    assert a["engine"] == "image" and a["build_id"] == f"{cached_image(elf).build_id:08x}"
    assert a["heaters_off"]
    # the host engine as robomat sim --ik-only runs it (its own CLI path is test_sim's)
    host = Chain(3, length_m=0.05)
    host.beam.enumerate()
    ref = solve(host, configurations.get("c").goal(3, 0.05), planar=False)
    assert a["ik"]["kappa"] == ref.kappa.tolist() and a["ik"]["sweeps"] == ref.sweeps
    ns = argparse.Namespace(engine="host", firmware=None, bus="uart")
    assert image_cli.beam_sim_factory(ns, Chain) is Chain


@pytest.mark.parametrize(("args", "message"), [
    ({"firmware": Path("x.elf")}, "--firmware needs --engine image"),
    ({"engine": "image", "firmware": Path("/nonexistent.elf")}, "no such file"),
    ({"engine": "image", "bus": "can"}, "no CAN driver"),
])
def test_engine_conflicts_are_one_line(args, message):
    ns = argparse.Namespace(**{"engine": "host", "firmware": None, "bus": "uart", **args})
    with pytest.raises(InputError, match=message):
        image_cli.beam_sim_factory(ns, object)
