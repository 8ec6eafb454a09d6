"""The paper's ten beam configurations a-j (data in ``shared/configurations.json``)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

from ..paths import SHARED
from . import kinematics as kin
from .kinematics import FloatArray

CONFIG_FILE = SHARED / "configurations.json"


@dataclass(frozen=True)
class Configuration:
    name: str
    title: str
    bend: tuple[tuple[Any, ...], ...]
    twist: tuple[tuple[Any, ...], ...]
    theta_max: float

    def profile(self, n: int, length: float) -> tuple[FloatArray, FloatArray]:
        """(kappa [1/m], tau [rad]) of an n-element beam of element length ``length``."""
        if n < 1:
            raise ValueError(f"n must be >= 1 element, got {n}")
        if not length > 0:
            raise ValueError(f"length must be > 0 m, got {length}")
        s = (np.arange(n) + 0.5) / n
        bend = _evaluate(self.bend, s)
        kappa = bend * self.theta_max / length
        return kappa, _evaluate(self.twist, s)

    def goal(self, n: int, length: float) -> FloatArray:
        """Tip pose of the configuration: the IK goal it stands for."""
        kappa, tau = self.profile(n, length)
        return kin.tip_pose(kappa, tau, length)


def _evaluate(pieces: tuple[tuple[Any, ...], ...], s: FloatArray) -> FloatArray:
    out = np.zeros_like(s)
    for idx, piece in enumerate(pieces):
        lo, hi = float(piece[0]), float(piece[1])
        last = idx == len(pieces) - 1
        mask = (s >= lo) & ((s <= hi) if last else (s < hi))
        coeffs = piece[2:]
        if coeffs and coeffs[0] == "sin":
            amp, cycles, phase = (float(c) for c in coeffs[1:4])
            out[mask] = amp * np.sin(2.0 * math.pi * (cycles * s[mask] + phase))
        else:
            out[mask] = sum(float(c) * s[mask] ** k for k, c in enumerate(coeffs))
    return out


@cache
def load() -> dict[str, Configuration]:
    data = json.loads(CONFIG_FILE.read_text())
    theta_max = float(data["theta_max_rad"])
    return {name: Configuration(name, spec["title"], tuple(map(tuple, spec["bend"])),
                                tuple(map(tuple, spec["twist"])), theta_max)
            for name, spec in data["configurations"].items()}


def get(name: str) -> Configuration:
    configs = load()
    if name not in configs:
        raise ValueError(f"unknown configuration {name!r}: choose one of "
                         f"{', '.join(sorted(configs))}")
    return configs[name]
