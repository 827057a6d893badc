"""The graph drawn over the lab: the global occupancy map, places and their goTo
edges, frontiers, objects, and the behaviors toward them (the paper's GUI colours:
places red, frontiers green, objects blue)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sgraph_link.graph import FRONTIER, OBJECT, PLACE, SituationalGraph  # noqa: E402
from sgraph_link.grid import FREE, OCCUPIED, Grid  # noqa: E402

BEHAVIOR_COLOURS = {"openDoor": "tab:purple", "requestTeleop": "tab:orange"}


def draw(sg: SituationalGraph, grid: Grid | None, path: Path, title: str = "", trail=None, walls=None) -> Path:
    fig, ax = plt.subplots(figsize=(10, 7.8), dpi=110)
    if grid is not None:
        img = np.full(grid.shape + (3,), 0.78)
        img[grid.cells == FREE] = (1.0, 1.0, 1.0)
        img[grid.cells == OCCUPIED] = (0.15, 0.15, 0.18)
        h, w = grid.shape
        ax.imshow(
            img,
            origin="lower",
            extent=(grid.x0, grid.x0 + w * grid.resolution, grid.y0, grid.y0 + h * grid.resolution),
            interpolation="nearest",
        )
    for x0, y0, x1, y1 in walls or []:
        ax.plot([x0, x1], [y0, y1], color="0.45", lw=1.0, ls=":")
    if trail is not None and len(trail):
        t = np.asarray(trail)
        ax.plot(t[:, 0], t[:, 1], color="tab:cyan", lw=1.0, alpha=0.8, label="robot path")
    for u, v, k, d in sg.edges(valid_only=False):
        (x0, y0), (x1, y1) = sg.xy(u), sg.xy(v)
        kind = sg.node(v)["kind"]
        if kind == PLACE:
            ax.plot([x0, x1], [y0, y1], color="tab:red", lw=1.6, alpha=0.7, zorder=2)
        elif kind == FRONTIER:
            ax.plot([x0, x1], [y0, y1], color="tab:green", lw=0.8, ls="--", alpha=0.7, zorder=2)
        else:
            ax.annotate(
                "",
                (x1, y1),
                (x0, y0),
                zorder=2,
                arrowprops=dict(
                    arrowstyle="->",
                    color=BEHAVIOR_COLOURS.get(k, "tab:blue"),
                    lw=1.5 if d["valid"] else 0.8,
                    ls="-" if d["valid"] else ":",
                ),
            )
    for n in sg.nodes(PLACE):
        x, y = sg.xy(n)
        ax.scatter([x], [y], s=90, color="tab:red", edgecolor="k", zorder=3)
        ax.text(x + 0.15, y + 0.15, n, fontsize=7, zorder=4)
    for n in sg.nodes(FRONTIER):
        x, y = sg.xy(n)
        ax.scatter([x], [y], s=50, color="tab:green", edgecolor="k", marker="D", zorder=3)
    for n in sg.nodes(OBJECT):
        x, y = sg.xy(n)
        node = sg.node(n)
        ax.scatter([x], [y], s=110, color="tab:blue", edgecolor="k", marker="s", zorder=3)
        ax.text(x + 0.2, y - 0.35, f"{n} ({node['status']})", fontsize=7, color="navy", zorder=4)
    ax.scatter([], [], s=90, color="tab:red", edgecolor="k", label="place")
    ax.scatter([], [], s=50, color="tab:green", edgecolor="k", marker="D", label="frontier")
    ax.scatter([], [], s=110, color="tab:blue", edgecolor="k", marker="s", label="object")
    ax.plot([], [], color="tab:orange", label="requestTeleop")
    ax.plot([], [], color="tab:purple", label="openDoor")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper right", fontsize=8, framealpha=0.9)
    ax.set_title(title or "Situational Graph over the lab")
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
