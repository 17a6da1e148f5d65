"""Per-map FAISS indexes of database embeddings, persisted as a validated folder.

A query of map m searches only the database scans of map m, so each map gets its own FAISS index.
The folder holds ``vectors.npy`` (all database embeddings, row i ↔ row i of ``meta.csv``),
``meta.csv`` (token, map, x, y, yaw, cell kx/ky/m, class id), ``schema.json`` (dimension, metric,
kind, model checksum, cell size, protocol, class-space checksum, version, counts) and, for
approximate kinds, one ``faiss/map_<i>.index`` per map. It is written to a temporary folder and
moved into place, so a reader never sees half an index.

Scores are "higher is more similar": the inner product for ``metric="ip"`` (normalised
embeddings) and −‖q − d‖ (negative Euclidean distance) for ``metric="l2"``.

Example::

    >>> import numpy as np
    >>> from pathlib import Path
    >>> from placecell.data.base import ScanRecord
    >>> from placecell.places.labels import ClassSpace
    >>> recs = [
    ...     ScanRecord(f"t{i}", "town", "s", i, float(i), 0.0, 0.0, Path("x")) for i in range(3)
    ... ]
    >>> vecs = np.eye(3, dtype=np.float32)
    >>> idx = PlaceIndex.build(vecs, recs, ClassSpace.from_records(recs), model_checksum="abc")
    >>> scores, rows = idx.search("town", vecs[[2]], k=1)
    >>> rows.tolist(), scores.tolist(), idx.schema["metric"]
    ([[2]], [[1.0]], 'ip')
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import uuid
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

import faiss
import numpy as np

from placecell import __version__
from placecell.data.base import ScanRecord
from placecell.errors import DataError
from placecell.evaluation.index_meta import IndexMeta
from placecell.places.labels import ClassSpace

if TYPE_CHECKING:
    import torch

SCHEMA_VERSION = 1
KINDS = ("exact", "hnsw", "ivfpq")
METRICS = ("ip", "l2")
IVFPQ_MIN_VECTORS = (
    39 * 256
)  # FAISS wants 39 training vectors per PQ centroid; smaller maps stay exact
REBUILD_HINT = (
    "Rebuild it with `placecell index --checkpoint CKPT --dataroot DATAROOT --out {folder}`"
)


def model_checksum(model: torch.nn.Module) -> str:
    """sha256 of a model's state_dict (names, dtypes, shapes and bytes): an index is tied to one
    model."""
    import torch

    h = hashlib.sha256(b"placecell-model-v1\0")
    for name, tensor in sorted(model.state_dict().items()):
        t = tensor.detach().cpu().contiguous()
        h.update(f"{name}\0{t.dtype}\0{tuple(t.shape)}\0".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()


class PlaceIndex:
    """Database embeddings of several maps, one FAISS index per map; build, search, save, load."""

    def __init__(
        self, vectors: np.ndarray, meta: IndexMeta, schema: dict[str, Any], indexes: dict[str, Any]
    ) -> None:
        self.vectors = vectors
        self.meta = meta
        self.schema = schema
        self._indexes = indexes
        self._rows = {name: np.flatnonzero(np.array(meta.map) == name) for name in indexes}
        # every map at once: FAISS searches the per-map indexes and merges them by score
        self._shards = faiss.IndexShards(int(schema["dimension"]), False, True)
        for name in self.maps:
            self._shards.add_shard(indexes[name])
        self._shard_rows = np.concatenate([self._rows[n] for n in self.maps] or [np.zeros(0, int)])

    @property
    def maps(self) -> list[str]:
        return sorted(self._indexes)

    def rows_of(self, map_name: str) -> np.ndarray:
        """Global database rows (into :attr:`meta`) of one map."""
        return self._rows[self._check_map(map_name)]

    @classmethod
    def build(
        cls,
        vectors: np.ndarray,
        records: Sequence[ScanRecord],
        classes: ClassSpace,
        *,
        model_checksum: str,
        protocol: str = "paper",
        kind: str = "exact",
        metric: str = "auto",
        hnsw_m: int = 32,
        ef_search: int = 128,
        ef_construction: int = 200,
        ivf_nlist: int | None = None,
        pq_m: int | None = None,
        nprobe: int = 16,
    ) -> PlaceIndex:
        """Index ``vectors`` (N, D), row i being the embedding of ``records[i]``.

        ``metric="auto"`` picks inner product when every vector has unit norm (normalised
        embeddings), L2 otherwise. ``kind="hnsw"`` uses HNSW (``hnsw_m``, ``ef_search``);
        ``kind="ivfpq"`` uses IVF-PQ for large maps (maps too small to train it stay exact).
        """
        vectors = np.ascontiguousarray(vectors, dtype=np.float32)
        if vectors.ndim != 2 or len(vectors) != len(records):
            raise ValueError(
                f"vectors must be (N, D) with N = {len(records)} records, got {vectors.shape}"
            )
        if kind not in KINDS:
            raise ValueError(f"kind must be one of {KINDS}, got {kind!r}")
        if metric == "auto":
            norms = np.linalg.norm(vectors, axis=1)
            metric = "ip" if len(norms) and np.allclose(norms, 1.0, atol=1e-3) else "l2"
        if metric not in METRICS:
            raise ValueError(f"metric must be one of {METRICS} or 'auto', got {metric!r}")
        meta = IndexMeta.from_records(records, classes)
        params = {
            "hnsw_m": hnsw_m,
            "ef_search": ef_search,
            "ef_construction": ef_construction,
            "ivf_nlist": ivf_nlist,
            "pq_m": pq_m,
            "nprobe": nprobe,
        }
        indexes, map_entries = {}, []
        for i, name in enumerate(sorted(set(meta.map))):
            rows = np.flatnonzero(np.array(meta.map) == name)
            index, used = _make_index(vectors[rows], metric, kind, params)
            indexes[name] = index
            map_entries.append(
                {"name": name, "rows": int(len(rows)), "kind": used, "file": f"faiss/map_{i}.index"}
            )
        schema = {
            "format": "placecell-index",
            "schema_version": SCHEMA_VERSION,
            "placecell_version": __version__,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            "dimension": int(vectors.shape[1]),
            "metric": metric,
            "kind": kind,
            "params": params,
            "score": "inner product" if metric == "ip" else "negative L2 distance",
            "model_checksum": model_checksum,
            "cell_size": classes.cell_size,
            "protocol": protocol,
            "class_checksum": classes.checksum(),
            "num_classes": classes.num_classes,
            "counts": {e["name"]: e["rows"] for e in map_entries},
            "total": int(len(vectors)),
            "maps": map_entries,
        }
        return cls(vectors, meta, schema, indexes)

    def search(self, map_name: str, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-``k`` of each query (Q, D) among map ``map_name`` only.

        Returns ``scores`` (Q, k) float32 (higher = more similar, NaN pads) and ``db_rows`` (Q, k)
        int64 global rows into :attr:`meta` (-1 pads when the map has fewer than k scans).
        """
        index = self._indexes[self._check_map(map_name)]
        return self._search_in(index, self._rows[map_name], queries, k)

    def search_all(self, queries: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Top-``k`` over every map (for a scan whose map is unknown): the per-map indexes as
        one ``faiss.IndexShards``, whose merge by score is FAISS's own (one call, not one a map)."""
        return self._search_in(self._shards, self._shard_rows, queries, k)

    def _search_in(
        self, index: Any, rows_of: np.ndarray, queries: np.ndarray, k: int
    ) -> tuple[np.ndarray, np.ndarray]:
        queries = np.ascontiguousarray(np.atleast_2d(queries), dtype=np.float32)
        if queries.shape[1] != self.schema["dimension"]:
            raise ValueError(
                f"queries have dimension {queries.shape[1]}, "
                f"the index has {self.schema['dimension']}"
            )
        raw, local = index.search(queries, int(k))
        rows = np.where(local >= 0, rows_of[np.maximum(local, 0)], -1).astype(np.int64)
        if self.schema["metric"] == "ip":
            scores = raw.astype(np.float32)
        else:  # FAISS returns squared L2 distances
            scores = -np.sqrt(np.maximum(raw, 0)).astype(np.float32)
        scores[rows < 0] = np.nan
        return scores, rows

    def _check_map(self, map_name: str) -> str:
        if map_name not in self._indexes:
            raise KeyError(
                f"map {map_name!r} has no database scans in this index; maps: {self.maps}"
            )
        return map_name

    # persistence ------------------------------------------------------------------------------
    def save(self, folder: Path | str) -> Path:
        """Write the index folder atomically (temporary folder + rename); returns the folder."""
        folder = Path(folder)
        if folder.exists() and any(folder.iterdir()) and not (folder / "schema.json").exists():
            raise DataError(
                folder,
                "exists and is not a place index (no schema.json)",
                "Choose an empty or new --out folder",
            )
        folder.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.tmp-", dir=folder.parent))
        try:
            np.save(tmp / "vectors.npy", self.vectors)
            self.meta.write_csv(tmp / "meta.csv")
            for entry in self.schema["maps"]:
                if entry["kind"] != "exact":
                    (tmp / entry["file"]).parent.mkdir(exist_ok=True)
                    faiss.write_index(self._indexes[entry["name"]], str(tmp / entry["file"]))
            (tmp / "schema.json").write_text(json.dumps(self.schema, indent=2) + "\n")
            _swap_in(tmp, folder)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        return folder

    @classmethod
    def load(
        cls,
        folder: Path | str,
        expect_model_checksum: str | None = None,
        expect_cell_size: float | None = None,
        expect_class_checksum: str | None = None,
    ) -> PlaceIndex:
        """Read and validate an index folder; refuse one built for another model or cell size."""
        folder = Path(folder)
        hint = REBUILD_HINT.format(folder=folder)
        schema_path = folder / "schema.json"
        if not schema_path.is_file():
            raise DataError(
                folder,
                "is not a place index folder (no schema.json)",
                hint.replace("Rebuild", "Build"),
            )
        try:
            schema = json.loads(schema_path.read_text())
        except json.JSONDecodeError as exc:
            raise DataError(schema_path, f"is not valid JSON ({exc})", hint) from exc
        missing = {
            "format",
            "schema_version",
            "dimension",
            "metric",
            "kind",
            "model_checksum",
            "cell_size",
            "maps",
            "total",
            "class_checksum",
        } - set(schema)
        if schema.get("format") != "placecell-index" or missing:
            raise DataError(
                schema_path, f"is not a placecell index schema (missing {sorted(missing)})", hint
            )
        if int(schema["schema_version"]) > SCHEMA_VERSION:
            raise DataError(
                schema_path,
                f"has schema version {schema['schema_version']}, this placecell reads "
                f"up to {SCHEMA_VERSION}",
                "Upgrade placecell or rebuild the index",
            )
        if expect_model_checksum is not None and schema["model_checksum"] != expect_model_checksum:
            raise DataError(
                folder,
                f"was built with model {schema['model_checksum'][:12]}…, not with this "
                f"checkpoint's model {expect_model_checksum[:12]}…",
                hint,
            )
        if expect_cell_size is not None and float(schema["cell_size"]) != float(expect_cell_size):
            raise DataError(
                folder,
                f"was built with cell size {schema['cell_size']} m, not {expect_cell_size} m",
                hint,
            )
        if expect_class_checksum is not None and schema["class_checksum"] != expect_class_checksum:
            raise DataError(
                folder, "was built for another class space (class checksum differs)", hint
            )
        vectors = np.load(folder / "vectors.npy") if (folder / "vectors.npy").is_file() else None
        if vectors is None or vectors.shape != (schema["total"], schema["dimension"]):
            got = None if vectors is None else vectors.shape
            raise DataError(
                folder / "vectors.npy",
                f"holds {got}, the schema says ({schema['total']}, {schema['dimension']})",
                hint,
            )
        meta = IndexMeta.read_csv(folder / "meta.csv", float(schema["cell_size"]))
        if len(meta) != schema["total"]:
            raise DataError(
                folder / "meta.csv",
                f"has {len(meta)} rows, the schema says {schema['total']}",
                hint,
            )
        names = np.array(meta.map)
        indexes = {}
        for entry in schema["maps"]:
            rows = np.flatnonzero(names == entry["name"])
            if entry["kind"] == "exact":
                indexes[entry["name"]], _ = _make_index(
                    vectors[rows], schema["metric"], "exact", {}
                )
            else:
                index = faiss.read_index(str(folder / entry["file"]))
                _set_search_params(index, entry["kind"], schema.get("params", {}))
                indexes[entry["name"]] = index
            if indexes[entry["name"]].ntotal != len(rows) or len(rows) != entry["rows"]:
                raise DataError(
                    folder,
                    f"map {entry['name']!r} has {len(rows)} rows in meta.csv but "
                    f"{indexes[entry['name']].ntotal} vectors in its index",
                    hint,
                )
        return cls(vectors, meta, schema, indexes)


def _make_index(
    vectors: np.ndarray, metric: str, kind: str, params: dict[str, Any]
) -> tuple[Any, str]:
    """One map's FAISS index and the kind actually used (IVF-PQ needs enough vectors to train)."""
    d = vectors.shape[1]
    fmetric = faiss.METRIC_INNER_PRODUCT if metric == "ip" else faiss.METRIC_L2
    if kind == "ivfpq":
        nlist = params.get("ivf_nlist") or max(
            1, min(int(4 * np.sqrt(len(vectors))), len(vectors) // 39)
        )
        pq_m = params.get("pq_m") or max(m for m in range(1, max(d // 8, 1) + 1) if d % m == 0)
        if len(vectors) < max(39 * nlist, IVFPQ_MIN_VECTORS):
            kind = "exact"
        else:
            index = faiss.index_factory(d, f"IVF{nlist},PQ{pq_m}", fmetric)
            index.train(vectors)
    if kind == "hnsw":
        index = faiss.IndexHNSWFlat(d, int(params.get("hnsw_m", 32)), fmetric)
        index.hnsw.efConstruction = int(params.get("ef_construction", 200))
    if kind == "exact":
        index = faiss.IndexFlatIP(d) if metric == "ip" else faiss.IndexFlatL2(d)
    index.add(vectors)
    _set_search_params(index, kind, params)
    return index, kind


def _set_search_params(index: Any, kind: str, params: dict[str, Any]) -> None:
    if kind == "hnsw":
        index.hnsw.efSearch = int(params.get("ef_search", 128))
    elif kind == "ivfpq":
        faiss.extract_index_ivf(index).nprobe = int(params.get("nprobe", 16))


def _swap_in(tmp: Path, folder: Path) -> None:
    """Move a finished temporary folder to ``folder``, replacing an old index there."""
    if not folder.exists():
        os.replace(tmp, folder)
        return
    old = folder.parent / f".{folder.name}.old-{uuid.uuid4().hex[:8]}"
    os.replace(folder, old)
    os.replace(tmp, folder)
    shutil.rmtree(old, ignore_errors=True)
