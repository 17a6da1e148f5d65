"""Where a method fails under the autoplace split: Recall@1 at 9 m by the kind of revisit.

Each validation query is put in a bin by the distance to its nearest database frame (under 1 m,
1-3 m, 3-9 m: the same lane, the next lane, further) and by the heading against that frame
(the same direction or the opposite one). The table says how many queries each bin holds and
how often the method's top-1 lies within 9 m, read from the evaluation's ``retrievals.csv``.
A world whose queries sit mostly in the first bin is easy for any method; real fleets revisit
in other lanes and the other way more often.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from placecell.data import open_dataset
from placecell.evaluation.retrievals_csv import read_csv
from placecell.places.protocols import make_split

__all__ = ["revisit_breakdown", "BINS"]

BINS = ((0.0, 1.0), (1.0, 3.0), (3.0, 9.0))


def revisit_breakdown(root: Path, eval_dir: Path, query_set: str = "val") -> list[dict[str, Any]]:
    """Rows of (offset bin, direction, queries, share, Recall@1 at 9 m) for one evaluation of
    the world at ``root`` under the autoplace protocol."""
    split = make_split(open_dataset(root).records, "autoplace")
    ret, _ = read_csv((Path(eval_dir) / "retrievals.csv").read_text(encoding="utf-8"))
    row_of = {t: i for i, t in enumerate(ret.query_token)}
    cases = []
    for name in split.maps:
        db = split.database(name)
        if not db:
            continue
        xy = np.array([[r.x, r.y] for r in db])
        yaw = np.array([r.yaw for r in db])
        tree = cKDTree(xy)
        for q in split.queries(name, query_set, True):
            i = row_of.get(q.token)
            if i is None:
                continue
            dist, j = tree.query([q.x, q.y])
            turn = abs((q.yaw - yaw[j] + np.pi) % (2 * np.pi) - np.pi)
            top = ret.pose_xy[i, 0]
            hit = bool(np.isfinite(top).all() and np.hypot(*(top - ret.true_xy[i])) <= 9.0)
            cases.append((float(dist), turn > np.pi / 2, hit))
    rows = []
    total = max(len(cases), 1)
    for lo, hi in BINS:
        for opposite in (False, True):
            mine = [h for d, o, h in cases if lo <= d < hi and o == opposite]
            rows.append(
                {
                    "offset_m": f"{lo:g}-{hi:g}",
                    "direction": "opposite" if opposite else "same",
                    "queries": len(mine),
                    "share": round(len(mine) / total, 3),
                    "recall_9m": round(float(np.mean(mine)), 3) if mine else None,
                }
            )
    return rows
