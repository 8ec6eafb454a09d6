"""Plots shared by the CLI tools (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..validate import savefig
from . import kinematics as kin
from .kinematics import FloatArray


def pyplot():  # noqa: ANN201 - matplotlib's module type
    """matplotlib.pyplot on the non-interactive Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def beam_points(kappa: FloatArray, tau: FloatArray, length: float,
                samples: int = 8) -> FloatArray:
    """Points along the beam's centre line, ``samples`` per element: (n*samples + 1, 3)."""
    kappa = np.asarray(kappa, dtype=float)
    tau = np.asarray(tau, dtype=float)
    f = kin.frames(kappa, tau, length)
    if samples <= 1:  # the element ends only: the frames have them
        return np.array(f[:, :3, 3])
    fractions = np.linspace(1.0 / samples, 1.0, samples)
    pts = [f[0, :3, 3]]
    for i in range(kappa.shape[0]):
        # The first s metres of an element are the same arc with a shorter length.
        for frac in fractions:
            part = kin.element_transform(kappa[i], tau[i], frac * length)
            pts.append((f[i] @ part)[:3, 3])
    return np.array(pts)


def samples_for(n: int) -> int:
    """Points per element for a drawing of ``n`` elements: past 1,000 elements the arcs
    within one are below a pixel, and sampling them cost 2 minutes at 100,000."""
    return 8 if n <= 1000 else 1


@dataclass
class Shape:
    label: str
    kappa: FloatArray
    tau: FloatArray
    style: str = "-"
    color: str | None = None


def plot_beams(path: Path, shapes: Sequence[Shape], length: float,
               goal: FloatArray | None = None, title: str = "") -> Path:
    """Draw beams (and the goal pose's frame) in 3D; returns the path written."""
    plt = pyplot()
    path = Path(path)
    fig = plt.figure(figsize=(6.4, 5.6))
    ax = fig.add_subplot(projection="3d")
    n = max(len(s.kappa) for s in shapes)
    for shape in shapes:
        pts = beam_points(shape.kappa, shape.tau, length, samples_for(len(shape.kappa)))
        ax.plot(pts[:, 0], pts[:, 1], pts[:, 2], shape.style, color=shape.color, lw=2,
                label=shape.label)
    span = n * length
    if goal is not None:
        ax.scatter(*goal[:3, 3], color="C3", s=40, label="goal")
        for axis, color in zip(range(3), ("r", "g", "b"), strict=True):
            ax.quiver(*goal[:3, 3], *(goal[:3, axis] * 0.15 * span), color=color, lw=1)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_xlim(-span, span)
    ax.set_ylim(-span, span)
    ax.set_zlim(-0.2 * span, span)
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    try:
        savefig(fig, path, dpi=100)
    finally:
        plt.close(fig)
    return path
