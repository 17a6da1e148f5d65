"""retrievals.csv: one row per query, everything a metric needs, so every number can be recomputed.

:func:`write_csv` writes a :class:`~placecell.evaluation.metrics.Retrievals` with its ``#``
header (what every column means, and a ``# meta {json}`` line); :func:`read_csv` reads it back to
the same Retrievals, from which :func:`~placecell.evaluation.metrics.summarize` gives
``metrics.json`` again.
"""

from __future__ import annotations

import csv
import io
import json

import numpy as np

from placecell.evaluation.metrics import Retrievals

CSV_COLUMNS = (
    "query_token",
    "map",
    "query_set",
    "matched",
    "x",
    "y",
    "db_size",
    "positives_cell",
    "positives_pose",
    "db_tokens",
    "db_cell_x",
    "db_cell_y",
    "db_x",
    "db_y",
    "dist_cell",
    "dist_pose",
    "scores",
)
CSV_HELP = """\
placecell retrievals: one row per query. List columns hold the top-K in rank order, joined by ';'
(an empty entry = padding where the map's database has fewer than K scans).
query_token, map, query_set (val/test), matched (1 = the query's cell holds a database scan; recall
counts matched queries only), x, y (true position, m), db_size (scans in the map's database),
positives_cell / positives_pose (per radius of the meta line: database scans whose cell centre /
exact pose lies within it), db_tokens, db_cell_x / db_cell_y (cell centres = phi^-1 of the retrieved
scans), db_x / db_y (their exact poses), dist_cell / dist_pose (distances from the true position),
scores (higher = more similar). `placecell.evaluation.evaluate.recompute_from_csv` recomputes \
metrics.json from
this file alone."""


def write_csv(ret: Retrievals, meta: dict) -> str:
    """The CSV text of ``ret``: ``#`` comment lines (help, then ``# meta {json}``), header, rows."""
    buf = io.StringIO()
    for line in CSV_HELP.splitlines():
        buf.write(f"# {line}\n")
    buf.write(
        f"# meta {json.dumps({**meta, 'radii': [float(r) for r in ret.radii]}, sort_keys=True)}\n"
    )
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(CSV_COLUMNS)
    dc, dp = ret.dist("cell"), ret.dist("pose")
    for i in range(len(ret)):
        w.writerow(
            [
                ret.query_token[i],
                ret.map_name[i],
                ret.query_set[i],
                int(bool(ret.matched[i])),
                _num(ret.true_xy[i, 0]),
                _num(ret.true_xy[i, 1]),
                int(ret.db_size[i]),
                _join(ret.positives_cell[i], int),
                _join(ret.positives_pose[i], int),
                ";".join(ret.db_token[i]),
                _join(ret.cell_xy[i, :, 0]),
                _join(ret.cell_xy[i, :, 1]),
                _join(ret.pose_xy[i, :, 0]),
                _join(ret.pose_xy[i, :, 1]),
                _join(dc[i]),
                _join(dp[i]),
                _join(ret.score[i]),
            ]
        )
    return buf.getvalue()


def read_csv(text: str, source: str = "retrievals.csv") -> tuple[Retrievals, dict]:
    """Inverse of :func:`write_csv`: the retrievals and the meta dict. Raises ValueError naming
    ``source``."""
    lines = text.splitlines()
    meta_lines = [ln for ln in lines if ln.startswith("# meta ")]
    if not meta_lines:
        raise ValueError(f"{source}: no '# meta' line; this is not a placecell retrievals.csv")
    meta = json.loads(meta_lines[0][len("# meta ") :])
    rows = list(csv.reader(ln for ln in lines if not ln.startswith("#")))
    if not rows or tuple(rows[0]) != CSV_COLUMNS:
        raise ValueError(f"{source}: header {rows[0] if rows else None} is not {list(CSV_COLUMNS)}")
    col = {name: [r[j] for r in rows[1:]] for j, name in enumerate(CSV_COLUMNS)}

    def lists(name: str, dt: type = float) -> np.ndarray:
        return np.array(
            [_split(v, dt) for v in col[name]], dtype=np.float64 if dt is float else np.int64
        )

    n, radii = len(rows) - 1, tuple(float(r) for r in meta["radii"])
    k = max((len(v.split(";")) for v in col["db_tokens"]), default=0)
    shape2 = lambda a: a.reshape(n, len(radii))  # noqa: E731
    ret = Retrievals(
        col["query_token"],
        col["map"],
        col["query_set"],
        np.array([v == "1" for v in col["matched"]], dtype=bool),
        np.stack(
            [np.array(col["x"], dtype=np.float64), np.array(col["y"], dtype=np.float64)], axis=1
        ).reshape(n, 2),
        np.array(col["db_size"], dtype=np.int64),
        shape2(lists("positives_cell", int)),
        shape2(lists("positives_pose", int)),
        [v.split(";") for v in col["db_tokens"]],
        np.stack([lists("db_cell_x"), lists("db_cell_y")], axis=-1).reshape(n, k, 2),
        np.stack([lists("db_x"), lists("db_y")], axis=-1).reshape(n, k, 2),
        lists("scores").reshape(n, k),
        radii,
    )
    return ret, meta


def _num(v: float) -> str:
    """Shortest text that reads back to the same float64 (so recomputed metrics are equal); '' for
    NaN."""
    return "" if np.isnan(v) else repr(float(v))


def _join(values: np.ndarray, kind: type = float) -> str:
    return ";".join(str(int(v)) if kind is int else _num(v) for v in values)


def _split(text: str, kind: type) -> list:
    if kind is int:
        return [int(v) for v in text.split(";")] if text else []
    return [float(v) if v else float("nan") for v in text.split(";")]
