"""``placecell export``: the exported embedding model (ONNX through onnxruntime, TorchScript)
gives the checkpoint's embeddings to 1e-4, for any batch size, and refuses a tampered file."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import make_loop_world, tiny_config
from placecell.cli import app
from placecell.errors import CheckpointError
from placecell.evaluation.embed import embed_scan
from placecell.evaluation.retrieval import EmbedSettings
from placecell.models.trained import load_trained
from placecell.serve import export
from placecell.serve.export import export_model, load_exported
from placecell.serve.localizer import torch_embedder
from placecell.training.loop import train


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("export")
    world = make_loop_world(root / "world")
    run = train(tiny_config(world, root / "runs", "train.epochs=1", "train.val_every=0"))
    return run / "checkpoints" / "last.pt"


@pytest.fixture(scope="module")
def neck_checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("export-neck")
    world = make_loop_world(root / "world")
    run = train(
        tiny_config(
            world, root / "runs", "train.epochs=1", "train.val_every=0", "model.neck=batchnorm"
        )
    )
    return run / "checkpoints" / "last.pt"


@pytest.mark.parametrize("fmt,suffix", [("onnx", "onnx"), ("torchscript", "ts")])
def test_exported_model_gives_the_checkpoints_embeddings(checkpoint, tmp_path, fmt, suffix):
    check_export(checkpoint, tmp_path, fmt, suffix)


@pytest.mark.parametrize("fmt,suffix", [("onnx", "onnx"), ("torchscript", "ts")])
def test_an_exported_model_carries_the_embedding_neck(neck_checkpoint, tmp_path, fmt, suffix):
    assert load_trained(neck_checkpoint).model.neck is not None
    check_export(neck_checkpoint, tmp_path, fmt, suffix)


def check_export(checkpoint: Path, tmp_path: Path, fmt: str, suffix: str) -> None:
    """Export through the CLI; the exported model embeds as the checkpoint does, at any batch."""
    res = CliRunner().invoke(
        app,
        [
            "export",
            "--checkpoint",
            str(checkpoint),
            "--out",
            str(tmp_path / f"m.{suffix}"),
            "--format",
            fmt,
        ],
    )
    assert res.exit_code == 0, res.output
    model = load_exported(tmp_path / f"m.{suffix}")
    trained = load_trained(checkpoint)
    e = EmbedSettings.from_config(trained.config)
    rng = np.random.default_rng(3)
    scans = [rng.normal(0, 10, (2000 + 500 * i, 5)).astype(np.float32) for i in range(3)]
    ref = np.concatenate(
        [
            embed_scan(
                trained.model,
                s,
                f"t{i}",
                decimation=e.decimation,
                seed=e.seed,
                num_points=e.num_points,
            )
            for i, s in enumerate(scans)
        ]
    )
    for i, s in enumerate(scans):  # one at a time
        assert np.abs(model.embed_scan(s, f"t{i}") - ref[i : i + 1]).max() < 1e-4
    batch = np.stack([model.prepare(s, f"t{i}") for i, s in enumerate(scans)])
    got = model.embed(batch)  # a batch of another size than the export's example
    assert got.shape == ref.shape and np.abs(got - ref).max() < 1e-4
    assert np.allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-5)
    meta = json.loads((tmp_path / f"m.{suffix}.json").read_text())
    assert meta["format"] == fmt and meta["input"] == "points"
    assert meta["input_shape"] == [e.num_points or batch.shape[1], 5]
    assert meta["centroids"] == trained.model.encoder.centroid_counts  # FPS in the pre-step


def test_a_graph_with_fps_inside_gives_the_same_embeddings(checkpoint, tmp_path, monkeypatch):
    """Exports of the first sidecar version traced FPS into the graph; they still load, and both
    kinds agree."""
    rng = np.random.default_rng(4)
    scan = rng.normal(0, 10, (3000, 5)).astype(np.float32)
    outside = load_exported(export_model(checkpoint, tmp_path / "out.onnx", "onnx"))
    monkeypatch.setattr(export, "centroid_counts", lambda model: [])
    inside = load_exported(export_model(checkpoint, tmp_path / "in.onnx", "onnx"))
    assert inside.meta["centroids"] == [] and len(outside.meta["centroids"]) > 0
    assert np.abs(inside.embed_scan(scan, "s") - outside.embed_scan(scan, "s")).max() < 1e-5


def test_a_tampered_export_is_refused(checkpoint, tmp_path):
    path = export_model(checkpoint, tmp_path / "m.onnx", "onnx")
    path.write_bytes(path.read_bytes()[:-10])
    with pytest.raises(CheckpointError, match="sha256"):
        load_exported(path)
    (tmp_path / "m.onnx.json").unlink()
    with pytest.raises(CheckpointError, match="sidecar"):
        load_exported(path)
    res = CliRunner().invoke(
        app,
        [
            "export",
            "--checkpoint",
            str(checkpoint),
            "--out",
            str(tmp_path / "x"),
            "--format",
            "tflite",
        ],
    )
    assert res.exit_code != 0 and "onnx, torchscript" in res.output


def test_the_torch_service_embeds_as_evaluation_does(checkpoint):
    """The ``--checkpoint`` service runs FPS in numpy on CPU; the embeddings are evaluation's."""
    embedder = torch_embedder(checkpoint)
    trained = load_trained(checkpoint)
    e = EmbedSettings.from_config(trained.config)
    scans = [np.random.default_rng(i).normal(0, 10, (2500, 5)).astype(np.float32) for i in (5, 6)]
    batch = np.stack([embedder.prepare(s, f"s{i}") for i, s in enumerate(scans)])
    for i, (s, got) in enumerate(zip(scans, embedder.embed(batch))):
        ref = embed_scan(
            trained.model, s, f"s{i}", decimation=e.decimation, seed=e.seed, num_points=e.num_points
        )
        assert np.abs(got - ref[0]).max() < 1e-5
