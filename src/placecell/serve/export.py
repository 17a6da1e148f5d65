"""Export the embedding model without its decoder: TorchScript or ONNX, with a sidecar of what
its input must be.

The exported graph takes what the model takes after the data pipeline's evaluation view
(:mod:`placecell.models.views`): for PointNet++ the decimated point set (B, N, 5) float32, for the
range-image encoder the image (B, 1, H, W). It returns the embedding (B, D), L2-normalised when
the model normalises. Two small numpy pre-steps stay outside the graph:

* the view (seeded decimation, fixed size, projection): :meth:`Exported.prepare`, per scan;
* PointNet++'s farthest-point sampling: :meth:`Exported.embed` computes every level's indices
  with :func:`~placecell.models.sampling.farthest_point_chain` and feeds them to the graph as
  ``centroids0``, ``centroids1``, ... (B, S_l) int64. Traced, FPS unrolls into five nodes per
  centroid, about 1,600 for the lite model, and took two thirds of the graph's time; in numpy
  it costs about 3 ms per scan. Ball query, the shared MLPs and pooling stay in the graph.

Files: ``M`` (``.onnx`` or ``.ts``) and ``M.json``: format, input shape, the FPS centroid
counts, decimation, eval seed, embedding size, the checkpoint's model checksum and the sha256 of
``M``, checked on load. Version-1 files (FPS inside the graph) still load.

Example::

    path = export_model("runs/latest/checkpoints/best.pt", "model.onnx", "onnx")
    model = load_exported(path)
    emb = model.embed_scan(points, token="scan")   # (1, D)
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch

from placecell.config import AugmentConfig
from placecell.config.model import ModelConfig
from placecell.errors import CheckpointError
from placecell.evaluation.index import model_checksum
from placecell.evaluation.retrieval import EmbedSettings
from placecell.models.place_model import PlaceModel
from placecell.models.sampling import farthest_point_chain
from placecell.models.trained import load_trained
from placecell.models.views import ScanView, make_view, model_view
from placecell.runs import atomic_write_bytes, atomic_write_text

Format = Literal["onnx", "torchscript"]
FORMATS: tuple[str, ...] = ("onnx", "torchscript")
SIDECAR_VERSION = 2
OPSET = 17


class _Standardise(torch.nn.Module):
    """The embedding neck in eval mode, ``(x − μ) / √(σ² + ε)``, as plain arithmetic: ONNX
    cannot export a BatchNorm whose channel count the traced graph does not know."""

    def __init__(self, neck: torch.nn.modules.batchnorm._BatchNorm) -> None:
        super().__init__()
        self.register_buffer("mean", neck.running_mean.detach().clone())
        self.register_buffer("scale", torch.rsqrt(neck.running_var.detach() + neck.eps))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) * self.scale


class _Embedding(torch.nn.Module):
    """The place model's ``embed`` as ``forward``: the decoder is not part of the graph, and
    PointNet++ takes its FPS indices as inputs."""

    def __init__(self, model: torch.nn.Module) -> None:
        super().__init__()
        neck = None if model.neck is None else _Standardise(model.neck)
        self.model = PlaceModel(model.encoder, None, bool(model.normalize), neck=neck)

    def forward(self, x: torch.Tensor, *centroids: torch.Tensor) -> torch.Tensor:
        return self.model.embed(x, list(centroids))


def centroid_counts(model: torch.nn.Module) -> list[int]:
    """The FPS centroids per level the pre-step computes ([] for encoders that sample none)."""
    return list(getattr(model.encoder, "centroid_counts", []))


def sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def sidecar_path(path: Path) -> Path:
    return path.with_name(path.name + ".json")


def export_model(
    checkpoint: Path | str, out: Path | str, fmt: Format = "onnx", batch: int = 2
) -> Path:
    """Write the embedding model of ``checkpoint`` to ``out`` in ``fmt`` and its sidecar."""
    if fmt not in FORMATS:
        raise ValueError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    trained = load_trained(checkpoint, "cpu")
    model = trained.model.eval()
    e = EmbedSettings.from_config(trained.config)
    augment = AugmentConfig(decimation=e.decimation, num_points=e.num_points)
    view = model_view(model, augment)
    example_scan = np.random.default_rng(0).normal(0, 20, (40_000, 5)).astype(np.float32)
    one = view.eval(example_scan, "export", e.seed)
    example = torch.from_numpy(np.stack([one] * batch))
    counts = centroid_counts(model)
    inputs = (example, *(torch.from_numpy(c) for c in _centroids(example.numpy(), counts)))
    names = ["points", *(f"centroids{i}" for i in range(len(counts)))]
    net = _Embedding(model).eval()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp")
    with torch.inference_mode(False), torch.no_grad():
        if fmt == "torchscript":
            traced = torch.jit.trace(net, inputs, check_trace=False)
            traced.save(str(tmp))
        else:
            torch.onnx.export(
                net,
                inputs,
                str(tmp),
                input_names=names,
                output_names=["embedding"],
                dynamic_axes={n: {0: "batch"} for n in [*names, "embedding"]},
                opset_version=OPSET,
                dynamo=False,
            )
    atomic_write_bytes(out, tmp.read_bytes())
    tmp.unlink(missing_ok=True)
    meta = {
        "version": SIDECAR_VERSION,
        "format": fmt,
        "input": "range_image" if one.ndim == 3 else "points",
        "input_shape": list(one.shape),
        "centroids": counts,
        "decimation": e.decimation,
        "num_points": e.num_points,
        "eval_seed": e.seed,
        "embedding_dim": int(model.embedding_dim),
        "normalized": bool(model.normalize),
        "model_checksum": model_checksum(model),
        "checkpoint": str(Path(checkpoint)),
        "sha256": sha256(out),
    }
    atomic_write_text(sidecar_path(out), json.dumps(meta, indent=2) + "\n")
    return out


@dataclass
class Exported:
    """A loaded exported model: ``embed`` on prepared inputs, ``embed_scan`` on a raw scan."""

    path: Path
    meta: dict[str, Any]
    run: Any  # (B, ...) float32 array → (B, D) float32 array
    view: ScanView

    @property
    def model_checksum(self) -> str:
        return str(self.meta["model_checksum"])

    def prepare(self, points: np.ndarray, token: str) -> np.ndarray:
        """The evaluation view of one scan (seeded by ``token``), as the checkpoint's."""
        return self.view.eval(points, token, int(self.meta["eval_seed"]))

    def embed(self, batch: np.ndarray) -> np.ndarray:
        """Prepared inputs (B, ...) → embeddings (B, D), FPS computed first where needed."""
        x = np.ascontiguousarray(batch, dtype=np.float32)
        return np.asarray(self.run(x, *_centroids(x, self.meta.get("centroids", []))))

    def embed_scan(self, points: np.ndarray, token: str) -> np.ndarray:
        return self.embed(self.prepare(points, token)[None])


def load_exported(path: Path | str, threads: int | None = None) -> Exported:
    """An exported model, its sidecar checked (the file's sha256); ONNX runs in onnxruntime."""
    path = Path(path)
    side = sidecar_path(path)
    try:
        meta = json.loads(side.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise CheckpointError(
            side,
            f"cannot read the exported model's sidecar ({type(exc).__name__})",
            "export the model again with `placecell export`",
        ) from None
    if not path.is_file() or sha256(path) != meta.get("sha256"):
        raise CheckpointError(
            path,
            "the exported model is missing or does not match its sidecar's sha256",
            "export the model again with `placecell export`",
        )
    augment = AugmentConfig(decimation=int(meta["decimation"]), num_points=meta["num_points"])
    spec = ModelConfig(encoder="range_image") if meta["input"] == "range_image" else None
    view = make_view(spec, augment)
    if meta["format"] == "onnx":
        import onnxruntime as ort

        options = ort.SessionOptions()
        if threads:
            options.intra_op_num_threads = threads
        session = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        options.add_free_dimension_override_by_name("batch", 1)
        single = ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
        names = [i.name for i in session.get_inputs()]

        def run(*arrays: np.ndarray) -> np.ndarray:
            s = single if len(arrays[0]) == 1 else session
            return s.run(None, dict(zip(names, arrays)))[0]
    else:
        module = torch.jit.load(str(path), map_location="cpu").eval()

        def run(*arrays: np.ndarray) -> np.ndarray:
            with torch.inference_mode():
                return module(*(torch.from_numpy(a) for a in arrays)).numpy()

    return Exported(path, meta, run, view)


def _centroids(points: np.ndarray, counts: list[int]) -> list[np.ndarray]:
    return farthest_point_chain(points[..., :3], counts) if counts else []
