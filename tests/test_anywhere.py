"""After ``pip install``, the commands find their presets from any folder, and write under
``$PLACECELL_HOME`` when it is set (the current folder otherwise)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import yaml

from helpers import make_loop_world, tiny_overrides

REPO = Path(__file__).resolve().parents[1]
PLACECELL = Path(sys.executable).parent / "placecell"  # the console script pip installed


def placecell(*args: str, cwd: Path, home: Path | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "PLACECELL_HOME"}
    if home is not None:
        env["PLACECELL_HOME"] = str(home)
    return subprocess.run(
        [str(PLACECELL), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


def outside_repo(path: Path) -> Path:
    assert REPO not in path.resolve().parents, f"{path} lies inside the repository"
    return path


def test_presets_and_help_work_outside_the_repository(tmp_path: Path) -> None:
    here = outside_repo(tmp_path)
    listing = placecell("configs", cwd=here)
    assert listing.returncode == 0, listing.stderr
    for name in ("paper", "paper-exact", "lite", "demo", "oxford", "lite-contrastive"):
        assert name in listing.stdout
    dumped = placecell("dump-config", "--config", "lite", "train.epochs=3", cwd=here)
    assert dumped.returncode == 0, dumped.stderr
    cfg = yaml.safe_load(dumped.stdout)
    assert cfg["model"]["preset"] == "lite" and cfg["train"]["epochs"] == 3
    assert placecell("demo", "--help", cwd=here).returncode == 0
    assert placecell("train", "--help", cwd=here).returncode == 0


def test_an_unknown_preset_names_itself_and_the_presets(tmp_path: Path) -> None:
    bad = placecell("dump-config", "--config", "nonesuch", cwd=outside_repo(tmp_path))
    assert bad.returncode == 2
    assert "nonesuch" in bad.stderr and "lite" in bad.stderr and "Traceback" not in bad.stderr


def test_a_local_file_wins_over_the_preset_of_that_name(tmp_path: Path) -> None:
    (tmp_path / "lite").write_text("train:\n  epochs: 7\n")
    dumped = placecell("dump-config", "--config", "lite", cwd=outside_repo(tmp_path))
    assert yaml.safe_load(dumped.stdout)["train"]["epochs"] == 7


def test_train_and_evaluate_from_another_folder_write_under_placecell_home(tmp_path: Path) -> None:
    home, elsewhere = tmp_path / "home", outside_repo(tmp_path / "elsewhere")
    elsewhere.mkdir()
    make_loop_world(home / "worlds" / "loop")
    trained = placecell(
        "train",
        "--config",
        "lite",
        *tiny_overrides("train.epochs=1", "train.val_every=0"),
        "data.dataroot=worlds/loop",
        cwd=elsewhere,
        home=home,
    )
    assert trained.returncode == 0, trained.stderr[-2000:]
    latest = home / "runs" / "latest"
    assert (latest / "checkpoints" / "last.pt").is_file()
    evaluated = placecell("evaluate", "--run", str(latest), cwd=elsewhere, home=home)
    assert evaluated.returncode == 0, evaluated.stderr[-2000:]
    metrics = json.loads(next(latest.resolve().glob("eval-*/metrics.json")).read_text())
    assert metrics["num_classes"] > 0 and "val" in metrics["metrics"]["sets"]
    assert list(elsewhere.iterdir()) == []  # nothing landed in the current folder
