"""`teleop bench latency --compare REV`: the given commit and the working tree measured
alternately in one session, each stage side by side, so that a stage that grows is seen
before it lands (a figure from another day, on a machine otherwise loaded, is not a
baseline).

The commit is checked out into a temporary git worktree and run with the same Python
environment; the rounds alternate (REV, tree, REV, tree ...) so that a machine that
gets busier part-way through weighs on both alike.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from teleop_benchmarks.latency.analyse import keyframes

#: A figure of the tree this much above the commit's (and by at least GREW_MS for a
#: time) is flagged as grown; fps and quality figures flag a fall instead.
GREW_SHARE = 0.10
GREW_MS = 1.0
HIGHER_IS_BETTER = ("fps", "psnr", "ssim")
NEITHER = ("kbit",)  # the rate sent is shown, never called better or worse by itself
NOT_IN_GIT = ("webxr_client/node_modules",)


def repository_root(start: Path) -> Path:
    out = subprocess.run(["git", "rev-parse", "--show-toplevel"], cwd=start, capture_output=True, text=True, check=True)
    return Path(out.stdout.strip())


def _bench_args(argv: list[str]) -> list[str]:
    """The bench's own command line without --compare, --rounds, --json and --out (each
    side gets its own)."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
            continue
        if a in ("--compare", "--rounds", "--json", "--out"):
            skip = True
            continue
        if a.split("=", 1)[0] in ("--compare", "--rounds", "--json", "--out"):
            continue
        out.append(a)
    return out


def _run_side(root: Path, args: list[str], work: Path, label: str) -> dict:
    figures = work / f"{label}.json"
    cmd = [sys.executable, "-m", "teleop_server.cli", "bench", "latency", *args]
    cmd += ["--json", str(figures), "--out", str(work / label)]
    env = dict(os.environ, PYTHONPATH=str(root))  # that tree's modules before the installed ones
    print(f"\n== {label} ({root})", flush=True)
    subprocess.run(cmd, cwd=root, env=env, check=True)
    return with_stages(json.loads(figures.read_text()), work / label / "latency.json")


def with_stages(flat: dict, results_path: Path) -> dict:
    """Each run's stage p50s and sent rate from its full results, which older commits
    write too (their flat figures may not carry them), so that every stage compares."""
    if not results_path.exists():
        return flat
    for r in json.loads(results_path.read_text()):
        for stage, p in r.get("stages_ms", {}).items():
            if p.get("n"):
                flat.setdefault(f"{r['name']}.stage_{stage}_ms_p50", p["p50"])
        if "encoded_kbit_per_s" in r:
            flat.setdefault(f"{r['name']}.sent_kbit_per_s", r["encoded_kbit_per_s"])
        raw = results_path.parent / "raw" / f"{r['name']}.json"
        if f"{r['name']}.keyframes" not in flat and raw.exists():
            count = keyframes(json.loads(raw.read_text()).get("raw", {}))
            if count is not None:
                flat[f"{r['name']}.keyframes"] = count
    return flat


def compare(rev: str, argv: list[str], rounds: int = 2, out_dir: Path | None = None) -> dict:
    """Run the bench at `rev` and on the working tree, alternately `rounds` times each."""
    tree = repository_root(Path(__file__).resolve().parent)
    work = Path(out_dir or tempfile.mkdtemp(prefix="teleop-compare-"))
    work.mkdir(parents=True, exist_ok=True)
    worktree = Path(tempfile.mkdtemp(prefix="teleop-rev-")) / "tree"
    subprocess.run(["git", "worktree", "add", "--detach", str(worktree), rev], cwd=tree, check=True)
    for kept in NOT_IN_GIT:  # what the set-up installed beside the sources, shared by both sides
        if (tree / kept).exists() and not (worktree / kept).exists():
            (worktree / kept).symlink_to(tree / kept)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", rev], cwd=tree, capture_output=True, text=True, check=True
    ).stdout.strip()
    args = _bench_args(argv)
    sides: dict[str, list[dict]] = {commit: [], "tree": []}
    try:
        for i in range(rounds):
            sides[commit].append(_run_side(worktree, args, work, f"{commit}-{i + 1}"))
            sides["tree"].append(_run_side(tree, args, work, f"tree-{i + 1}"))
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(worktree)], cwd=tree, check=False)
        shutil.rmtree(worktree.parent, ignore_errors=True)
    table = side_by_side(sides[commit], sides["tree"])
    text = format_table(table, commit)
    (work / "compare.md").write_text(text)
    print("\n" + text)
    print(f"\n(each side's runs and plots in {work}/)")
    return {"commit": commit, "rows": table, "grown": [r["figure"] for r in table if r["grown"]]}


def side_by_side(before: list[dict], after: list[dict]) -> list[dict]:
    """Each figure both sides have: the median of its rounds, the change, and whether it grew."""
    rows = []
    keys = [k for k in after[0] if all(k in d for d in before + after)]
    for key in keys:
        a = [float(d[key]) for d in before if isinstance(d[key], int | float)]
        b = [float(d[key]) for d in after if isinstance(d[key], int | float)]
        if not a or not b or key.endswith("_n"):
            continue
        ma, mb = statistics.median(a), statistics.median(b)
        if math.isnan(ma) or math.isnan(mb):
            continue
        better_high = any(w in key.rsplit(".", 1)[-1] for w in HIGHER_IS_BETTER)
        change = (mb - ma) / abs(ma) if ma else 0.0
        if any(w in key for w in NEITHER):
            grown = False
        elif better_high:
            grown = change < -GREW_SHARE
        else:
            grown = change > GREW_SHARE and ("_ms" not in key or mb - ma > GREW_MS)
        rows.append({"figure": key, "before": ma, "after": mb, "change": change, "grown": grown})
    return rows


def format_table(rows: list[dict], commit: str) -> str:
    lines = [f"| figure | {commit} | working tree | change | |", "| --- | --- | --- | --- | --- |"]
    for r in rows:
        flag = "worse" if r["grown"] else ""
        lines.append(f"| {r['figure']} | {r['before']:.2f} | {r['after']:.2f} | {100 * r['change']:+.0f} % | {flag} |")
    return "\n".join(lines)
