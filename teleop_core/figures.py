"""A benchmark's figure: drawn off-screen, laid out, stamped with the commit it ran on (a
figure in the docs names it), saved as a PNG and closed, the same way for every bench."""

from __future__ import annotations

import contextlib
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any


def commit_label(cwd: Path | None = None) -> str:
    """The commit the figures ran on, or 'no commit' outside a clone."""
    try:
        run = lambda *a: subprocess.run(["git", *a], capture_output=True, text=True, timeout=5, cwd=cwd)  # noqa: E731
        head, dirty = run("rev-parse", "--short", "HEAD"), run("status", "--porcelain", "-uno")
    except (OSError, subprocess.TimeoutExpired):
        return "no commit"
    if head.returncode != 0:
        return "no commit"
    return f"commit {head.stdout.strip()}" + (" with changes" if dirty.stdout.strip() else "")


@contextlib.contextmanager
def figure(path: Path, *grid: int, dpi: int = 110, stamp: bool = True, **subplots: Any) -> Iterator[tuple]:
    """`with figure(out / "x.png", 1, 2, figsize=(10, 4)) as (fig, axes): ...`: the axes as
    `plt.subplots(*grid, **subplots)` makes them; on leaving, the figure is laid out, its
    corner names the commit, it is written (its folder made) and closed, even on an error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(*grid, **subplots)
    try:
        yield fig, axes
        fig.tight_layout()
        if stamp:
            fig.text(0.995, 0.005, commit_label(), ha="right", va="bottom", fontsize=7, color="grey")
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)
