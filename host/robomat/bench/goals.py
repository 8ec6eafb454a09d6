"""Random reachable goals and random initial conditions for the benchmarks.

A goal is reachable by construction: it is the tip pose of a configuration that the beam
can take. The configuration is smooth and its shape does not depend on n (a low-order
random Fourier profile over the normalised arc position s), so the goals of n = 10 and of
n = 10,000 are equally hard: the total bend sum|theta_i| and the total twist sum|tau_i| are
drawn in fixed ranges [rad] and shared out over the elements, which also keeps every
element well inside the bend limit at large n.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..reference import kinematics as kin
from ..reference.kinematics import FloatArray

#: Range of the total bend sum|theta_i| [rad] of a random goal configuration.
TOTAL_BEND_RAD = (1.0, 2.0)
#: Range of the total twist sum|tau_i| [rad] of a random goal configuration.
TOTAL_TWIST_RAD = (0.5, 2.0)
#: Fourier modes of the random profiles (0 = constant, k = k half-waves along the beam).
MODES = 4
#: Largest per-element bend of a goal configuration, as a fraction of theta_max: keeps the
#: goal strictly inside the bend limit, so it is never the limit itself that makes it hard.
BEND_MARGIN = 0.9


@dataclass(frozen=True)
class Goal:
    """A random reachable goal: the configuration it was made from and its tip pose."""

    kappa: FloatArray
    tau: FloatArray
    pose: FloatArray
    total_bend_rad: float
    total_twist_rad: float


def _fourier_profile(rng: np.random.Generator, s: FloatArray, modes: int) -> FloatArray:
    """sum_k a_k cos(pi k s + phi_k), a_k ~ N(0, 1/(k+1)): smooth, low order, random sign."""
    out = np.zeros_like(s)
    for k in range(modes):
        out += rng.normal() / (k + 1.0) * np.cos(math.pi * k * s + rng.uniform(0.0, 2 * math.pi))
    return out


def _scaled(profile: FloatArray, total: float) -> FloatArray:
    norm = float(np.sum(np.abs(profile)))
    if norm < 1e-12:  # a degenerate draw: fall back to a constant profile
        profile, norm = np.ones_like(profile), float(profile.size)
    return profile * (total / norm)


def random_goal(rng: np.random.Generator, n: int, length: float,
                theta_max: float = 0.5, planar: bool = False) -> Goal:
    """A smooth random configuration within the bend limit and its tip pose."""
    if n < 1:
        raise ValueError(f"n must be >= 1 element, got {n}")
    if not length > 0.0:
        raise ValueError(f"length must be > 0 m, got {length}")
    s = (np.arange(n) + 0.5) / n
    total_bend = rng.uniform(*TOTAL_BEND_RAD)
    theta = _scaled(_fourier_profile(rng, s, MODES), total_bend)
    # At small n the total bend may not fit under the per-element limit: clip (the goal
    # stays reachable, only a little less bent).
    theta = np.clip(theta, -BEND_MARGIN * theta_max, BEND_MARGIN * theta_max)
    total_twist = rng.uniform(*TOTAL_TWIST_RAD)
    tau = np.zeros(n) if planar else _scaled(_fourier_profile(rng, s, MODES), total_twist)
    kappa = theta / length
    return Goal(kappa=kappa, tau=tau, pose=kin.tip_pose(kappa, tau, length),
                total_bend_rad=float(np.sum(np.abs(theta))),
                total_twist_rad=float(np.sum(np.abs(tau))))


def random_start(rng: np.random.Generator, n: int, length: float, theta_max: float = 0.5,
                 twist_range_rad: float = math.pi) -> tuple[FloatArray, FloatArray]:
    """Random initial condition: theta_i uniform in [-theta_max, theta_max], tau_i uniform
    in [-twist_range, twist_range). Returns (kappa0 [1/m], tau0 [rad])."""
    theta = rng.uniform(-theta_max, theta_max, n)
    tau = rng.uniform(-twist_range_rad, twist_range_rad, n)
    return theta / length, tau


def trial_rng(seed: int, *keys: int) -> np.random.Generator:
    """An independent, reproducible stream per (seed, case, trial): the same goal for every
    method, whatever subset of sizes or methods runs."""
    return np.random.default_rng([int(seed), *(int(k) for k in keys)])
