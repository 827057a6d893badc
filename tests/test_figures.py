"""The benches' one figure helper: a PNG written where asked, stamped with the commit, and
no figure left open, even when drawing fails."""

import subprocess

import pytest

from teleop_core.figures import commit_label, figure


def test_a_figure_is_written_stamped_and_closed(tmp_path):
    import matplotlib.pyplot as plt

    out = tmp_path / "deep" / "x.png"
    with figure(out, 1, 2, figsize=(4, 2)) as (fig, axes):
        axes[0].plot([0, 1], [1, 0])
        texts = fig.texts
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [t.get_text() for t in texts] == [commit_label()]
    assert plt.get_fignums() == []


def test_a_drawing_that_fails_writes_nothing_and_leaves_no_figure_open(tmp_path):
    import matplotlib.pyplot as plt

    with pytest.raises(ZeroDivisionError), figure(tmp_path / "y.png") as (fig, ax):
        ax.plot([1 / 0])
    assert not (tmp_path / "y.png").exists() and plt.get_fignums() == []


def test_the_label_names_the_commit_and_changes(tmp_path):
    assert commit_label(tmp_path) == "no commit"
    git = lambda *a: subprocess.run(["git", *a], cwd=tmp_path, check=True, capture_output=True)  # noqa: E731
    git("init", "-q")
    (tmp_path / "f").write_text("1")
    git("add", "f")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "c")
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=tmp_path, capture_output=True, text=True)
    assert commit_label(tmp_path) == f"commit {head.stdout.strip()}"
    (tmp_path / "f").write_text("2")
    assert commit_label(tmp_path) == f"commit {head.stdout.strip()} with changes"
