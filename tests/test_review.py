"""The committed review set (recordings/review/) and the command that regenerates it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from particleviz import review, scenes
from particleviz.record import load_recording

pytestmark = pytest.mark.timeout(120)

ROOT = Path(__file__).resolve().parent.parent
REVIEW_DIR = ROOT / "recordings" / "review"


def expected_steps(name: str) -> list[int]:
    r = review.REVIEW[name]
    return list(range(0, r.steps + 1, r.every))


def test_every_scene_has_a_review_entry():
    assert list(review.REVIEW) == list(scenes.SCENES)


def tracked(path: str) -> list[str]:
    """The files git tracks under ``path`` (relative to the repository root)."""
    r = subprocess.run(["git", "ls-files", "--", path], cwd=ROOT, capture_output=True, text=True, check=True)
    return r.stdout.split()


def check_review_file(name: str, path: Path) -> None:
    assert path.stat().st_size < review.MAX_BYTES
    scene, frames = load_recording(path)
    assert scene.name == name and scene.extra.get("review") is True
    assert [f.step for f in frames] == expected_steps(name), "regenerate: the review table changed"
    centroids = np.array([f.positions.mean(axis=0) for f in frames if len(f.positions)])
    assert len(frames) >= 30 and np.ptp(centroids, axis=0).max() > 0.02  # enough frames, and it moves


@pytest.mark.parametrize("name", list(scenes.SCENES))
def test_committed_review_file(name, tmp_path):
    path = REVIEW_DIR / f"{name}.rrd"
    if not path.is_file():
        # a scene committed to the repository comes with its review file; a scene file just dropped into
        # particleviz/scenes/ (not in git yet) is recorded here, as record-review would, and checked alike
        assert f"particleviz/scenes/{name}.py" not in tracked("particleviz/scenes"), (
            f"{path} missing: run `particleviz record-review {name}` from the repository root")
        path = review.record(name, tmp_path)[0]
    check_review_file(name, path)


def test_every_committed_review_file_is_a_scene():
    names = [Path(p).stem for p in tracked("recordings/review") if p.endswith(".rrd")]
    assert set(names) <= set(scenes.SCENES), "a review file of no scene: remove it"


def test_gitignore_allows_exactly_the_review_files():
    # any scene's, so a new scene's review file can be committed without editing .gitignore
    names = [f"recordings/review/{n}.rrd" for n in [*scenes.SCENES, "a_new_scene"]]
    others = ["recordings/fountain.rrd", "recordings/x.mcap", "recordings/review/.cloth.rrd.partial",
              "recordings/review/notes.txt", "recordings/review/sub/cloth.rrd"]
    cmd = ["git", "check-ignore", "--no-index", "-v", "-n", *names, *others, "recordings/README.md"]
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    verdict = {}
    for line in r.stdout.splitlines():
        source, path = line.split("\t")
        pattern = "" if source == "::" else source.split(":", 2)[2]
        verdict[path] = bool(pattern) and not pattern.startswith("!")
    assert all(not verdict[n] for n in names), verdict
    assert all(verdict[o] for o in others), verdict
    assert not verdict["recordings/README.md"]


def test_regenerate_some_scenes(tmp_path, capsys):
    out = tmp_path / "rev"
    code = review.main(["--out", str(out), "worm", "rope"])  # in-process: test_unknown_scene_is_rejected
    stdout = capsys.readouterr().out  # runs the command in a process of its own
    assert code == 0
    assert sorted(p.name for p in out.iterdir()) == ["rope.rrd", "worm.rrd"]  # no partial files left
    for name in ("worm", "rope"):
        assert f"{name} " in stdout and str(out / f"{name}.rrd") in stdout
        _scene, frames = load_recording(out / f"{name}.rrd")
        assert [f.step for f in frames] == expected_steps(name)


def test_oversized_file_fails(tmp_path, capsys):
    code = review.main(["--out", str(tmp_path), "--max-bytes", "1000", "worm"])
    assert code == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "over 1,000 bytes" in err[0] and "worm.rrd" in err[0]


def test_unknown_scene_is_rejected(tmp_path):
    r = subprocess.run([sys.executable, "-m", "particleviz", "record-review", "--out", str(tmp_path), "nope"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown scene 'nope'" in r.stderr and "Traceback" not in r.stderr
