#!/usr/bin/env python3
"""Draw docs/architecture.svg: the host package's layers and the imports between them.

The layers are read from the import-linter contract in pyproject.toml (the rule `make lint`
enforces) and the arrows from the package's real import graph (grimp, which import-linter
uses), so the picture shows the rule and the code as they are. Run after moving modules:

    .venv/bin/python tools/architecture_figure.py [--out docs/architecture.svg]
"""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

import grimp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

#: What each package is, in a few words (the box's second line).
ROLES = {
    "cli": "the robomat command",
    "commands": "one subcommand each",
    "console": "prompt and --cmd scripts",
    "bench": "the paper's benchmarks",
    "sim": "plant, servos, chain, CAN, pty, image engine",
    "hardware": "Beam, Dynamixel, tendon, flashing, calibration files",
    "firmware": "the C core through cffi",
    "protocol": "spec, codec, framing, link",
    "reference": "float kinematics and IK",
    "validate": "argument checks",
    "_native": "cffi builds",
    "facts": "generated shared facts",
    "errors": "exception types",
    "paths": "tree locations",
}
PRODUCTION = {"hardware", "protocol", "firmware", "reference", "console"}
COLOURS = {"entry": "#dbe9f6", "production": "#dff0d8", "sim": "#fbe3d6", "base": "#eeeeee"}


def layers() -> list[list[str]]:
    """The layers contract of pyproject.toml, top first, each a list of sibling packages."""
    config = tomllib.loads((ROOT / "pyproject.toml").read_text())
    for contract in config["tool"]["importlinter"]["contracts"]:
        if contract["type"] == "layers":
            return [[p.strip() for p in layer.split("|")] for layer in contract["layers"]]
    raise SystemExit("pyproject.toml has no import-linter layers contract")


def package_imports(names: set[str]) -> set[tuple[str, str]]:
    """(importer, imported) pairs between the named top-level parts of robomat."""
    graph = grimp.build_graph("robomat")
    edges = set()
    for module in graph.modules:
        parts = module.split(".")
        if len(parts) < 2 or parts[1] not in names:
            continue
        for imported in graph.find_modules_directly_imported_by(module):
            target = imported.split(".")
            if len(target) >= 2 and target[1] in names and target[1] != parts[1]:
                edges.add((parts[1], target[1]))
    return edges


def kind(name: str) -> str:
    if name in ("cli", "commands", "bench"):
        return "entry"
    if name == "sim":
        return "sim"
    return "production" if name in PRODUCTION else "base"


def draw(out: Path) -> None:
    rows = layers()
    names = {n for row in rows for n in row}
    edges = package_imports(names)
    level = {n: i for i, row in enumerate(rows) for n in row}
    width, height, gap = 6.4, 0.72, 0.38
    boxes: dict[str, tuple[float, float, float]] = {}  # name -> (x0, y0, w)
    for i, row in enumerate(rows):
        y = -i * (height + gap)
        w = (width - 0.25 * (len(row) - 1)) / len(row)
        for j, name in enumerate(row):
            boxes[name] = (j * (w + 0.25), y, w)
    plt.rcParams["svg.hashsalt"] = "robomat-architecture"
    plt.rcParams["svg.fonttype"] = "none"  # text stays text: small, greppable
    fig, ax = plt.subplots(figsize=(10.0, 0.62 * len(rows) + 1.2))
    for name, (x, y, w) in boxes.items():
        ax.add_patch(FancyBboxPatch((x, y), w, height, boxstyle="round,pad=0.02,rounding_size=0.08",
                                    fc=COLOURS[kind(name)], ec="#555555", lw=0.8))
        ax.text(x + w / 2, y + height * 0.64, f"robomat.{name}", ha="center", va="center",
                fontsize=9.5, family="monospace", weight="bold")
        ax.text(x + w / 2, y + height * 0.27, ROLES.get(name, ""), ha="center", va="center",
                fontsize=7.5, color="#333333")
    # the real imports, from the code: what each part imports above the shared base (which
    # every layer may use), written beside its box; an arrow would cross every layer
    base = set(rows[-1]) | set(rows[-2])
    for name, (x, y, w) in boxes.items():
        if name in base:
            continue
        if x + w < width - 0.1:  # not the rightmost box of its row
            continue
        row = next(r for r in rows if name in r)
        lines = []
        for member in row:
            used = sorted({d for s_, d in edges if s_ == member and d not in base},
                          key=lambda n: (level[n], n))
            prefix = f"{member}: " if len(row) > 1 else ""
            lines.append(prefix + (", ".join(used) if used else "base only"))
        ax.text(width + 0.2, y + height / 2, "\n".join(lines), va="center", fontsize=7.5,
                color="#333333")
    ax.text(width + 0.2, height + 0.08, "imports (besides the base)", fontsize=8, weight="bold")
    top = 0.0 + height
    bottom_y = -(len(rows) - 1) * (height + gap)
    ax.add_patch(FancyArrowPatch((-0.45, top), (-0.45, bottom_y), arrowstyle="-|>",
                                 mutation_scale=14, lw=1.4, color="#555555"))
    ax.text(-0.6, (top + bottom_y) / 2, "imports point down only", rotation=90, ha="center",
            va="center", fontsize=8.5, color="#555555")
    legend = [("entry points", "entry"), ("production (never imports robomat.sim)",
               "production"), ("simulation", "sim"), ("shared base", "base")]
    for k, (label, key) in enumerate(legend):
        y = 1.05
        x = [0.0, 1.3, 4.55, 5.9][k]
        ax.add_patch(FancyBboxPatch((x, y), 0.25, 0.2, boxstyle="square,pad=0", fc=COLOURS[key],
                                    ec="#555555", lw=0.6))
        ax.text(x + 0.32, y + 0.1, label, va="center", fontsize=7.5)
    ax.text(width / 2, 1.55, "robomat host package: each layer imports only the layers below it",
            ha="center", fontsize=10.5)
    bottom = -(len(rows) - 1) * (height + gap)
    ax.set_xlim(-0.8, width + 3.2)
    ax.set_ylim(bottom - 0.2, 1.8)
    ax.axis("off")
    fig.tight_layout()
    fig.savefig(out, metadata={"Date": None})
    plt.close(fig)




def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "architecture.svg")
    args = parser.parse_args()
    draw(args.out)
    print(args.out)


if __name__ == "__main__":
    main()
