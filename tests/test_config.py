"""The typed config: YAML + dotted overrides, errors
that name the key and the source, dump round trip."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from placecell.config import Config, config_from_dict, dump, load_config
from placecell.config.presets import preset_dir
from placecell.errors import ConfigError

CONFIGS = preset_dir()


def test_defaults_are_the_papers() -> None:
    cfg = load_config()
    assert cfg.train.batch_size == 64
    assert cfg.model.resolved().embedding_dim == 512 and cfg.model.normalize
    assert cfg.augment.decimation == 20
    assert cfg.loss.neighbour_radius == 1
    assert cfg.eval.radii == [2.0, 5.0, 9.0, 18.0, 25.0]
    assert cfg.run.runs_dir == Path("runs")


def test_yaml_then_overrides_parsed_as_yaml_scalars(tmp_path: Path) -> None:
    f = tmp_path / "c.yaml"
    f.write_text("train:\n  epochs: 7\n  lr: 0.01\nmodel:\n  preset: lite\n")
    cfg = load_config(
        f,
        [
            "train.epochs=3",
            "model.embedding_dim=128",
            "train.max_steps=null",
            "eval.radii=[1, 2.5]",
            "data.holdout_map=boston-seaport",
            "model.normalize=false",
        ],
    )
    assert (
        cfg.train.epochs == 3 and cfg.train.lr == 0.01
    )  # override wins, file value kept otherwise
    assert (
        cfg.model.preset == "lite"
        and cfg.model.embedding_dim == 128
        and cfg.model.normalize is False
    )
    assert cfg.train.max_steps is None and cfg.eval.radii == [1.0, 2.5]
    assert cfg.data.holdout_map == "boston-seaport"


@pytest.mark.parametrize(
    "overrides, pattern",
    [
        (["train.epoch=3"], r"override 'train.epoch=3': train.epoch: unknown key"),
        (["train.epochs=abc"], r"override 'train.epochs=abc': train.epochs: .*integer.*'abc'"),
        (["model.embeding_dim=8"], r"model.embeding_dim: unknown key"),
        (["train.optimizer=lamb"], r"train.optimizer: Input should be 'adam', 'adamw' or 'sgd'"),
        (["trainepochs"], r"expected KEY.SUB=VALUE"),
        (["train.epochs=3", "train.epochs.x=1"], r"train.epochs is a value, not a section"),
        (["data.protocol=holdout"], r"data: .*needs data.holdout_map"),
    ],
)
def test_bad_overrides_fail_naming_the_key(overrides: list[str], pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        load_config(None, overrides)


def test_bad_file_fails_naming_the_file_and_key(tmp_path: Path) -> None:
    f = tmp_path / "bad.yaml"
    f.write_text("train:\n  epochs: 3\n  bach_size: 8\n")
    with pytest.raises(ConfigError) as exc:
        load_config(f, ["train.epochs=4"])  # the file is checked on its own first
    assert str(f) in str(exc.value) and "train.bach_size: unknown key" in str(exc.value)
    f.write_text("train: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(f)
    f.write_text("- a\n- b\n")
    with pytest.raises(ConfigError, match="top level must be a mapping"):
        load_config(f)
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "missing.yaml")


def test_dump_round_trips(tmp_path: Path) -> None:
    cfg = load_config(None, ["model.preset=lite", "train.epochs=5", "data.dataroot=/x/y"])
    f = tmp_path / "dumped.yaml"
    f.write_text(dump(cfg))
    assert load_config(f) == cfg
    assert config_from_dict(cfg.model_dump(mode="json")) == cfg


@pytest.mark.parametrize("name", ["paper", "lite", "demo"])
def test_shipped_presets_load(name: str) -> None:
    cfg = load_config(CONFIGS / f"{name}.yaml")
    assert isinstance(cfg, Config) and cfg.run.name == name
    if name == "paper":
        assert cfg.model.resolved().embedding_dim == 512 and cfg.augment.decimation == 20
        assert cfg.train.batch_size == 64 and cfg.model.normalize
    else:
        assert cfg.model.preset == "lite" and cfg.train.device == "cpu"


def test_paper_exact_is_the_paper_preset_without_the_learning_changes() -> None:
    """``paper-exact`` keeps the paper's recipe; ``paper`` differs from it only by the changes
    of the learning study (the decoders' own SGD, coarse levels, no yaw rotation, the embedding
    neck), never in data or in the model's encoder."""
    exact, paper = load_config("paper-exact"), load_config("paper")
    assert exact.train.head_optimizer == "same" and exact.train.head_lr is None
    assert exact.loss.levels == [] and exact.loss.targets == "mask"
    assert exact.data == paper.data and exact.model.neck == "none"
    assert exact.model.model_copy(update={"neck": paper.model.neck}) == paper.model
    assert exact.augment.yaw and not paper.augment.yaw and exact.eval == paper.eval
    assert exact.augment.model_copy(update={"yaw": False}) == paper.augment
    learning = {"head_optimizer", "head_lr", "head_weight_decay"}
    a, b = exact.train.model_dump(), paper.train.model_dump()
    assert {k for k in a if a[k] != b[k]} <= learning
    assert exact.loss.model_copy(update={"levels": paper.loss.levels}) == paper.loss


def test_dump_config_cli_prints_resolved_yaml_and_refuses_typos() -> None:
    from placecell.cli import app

    runner = CliRunner()
    res = runner.invoke(
        app, ["dump-config", "--config", str(CONFIGS / "lite.yaml"), "train.epochs=2"]
    )
    assert res.exit_code == 0, res.output
    assert "epochs: 2" in res.output and "preset: lite" in res.output
    res = runner.invoke(app, ["dump-config", "train.epochz=2"])
    assert res.exit_code != 0 and isinstance(res.exception, ConfigError)
    assert "train.epochz" in str(res.exception)
