"""``placecell view``: one evaluation's retrievals as an interactive page, optionally against a
second evaluation of the same queries.

Everything comes from the evaluation folder: ``retrievals.csv`` (queries, true positions, top-K
tokens, positions and scores), ``index/`` (the database trajectory) and ``metrics.json`` (the
dataset, whose scans give the BEV pictures). The page is one self-contained HTML file: the data
as JSON, the pictures as PNG data URLs, and a small script (``view.html``) that draws it.

Hit or miss at radius ``r`` is the evaluation's own rule: the top-1's distance (cell centre or
exact pose, as the evaluation scored) to the query's true position is at most ``r``; a query
without a database scan in reach is *unmatched*.
"""

from __future__ import annotations

import base64
import io
import json
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from placecell.data import open_dataset
from placecell.errors import DataError, ScanError
from placecell.evaluation.index import PlaceIndex
from placecell.evaluation.retrievals_csv import read_csv
from placecell.runs import atomic_write_text

RADII = (2.0, 5.0, 9.0, 18.0, 25.0)
BEV_PIXELS, BEV_RANGE = 96, 40.0  # a 80 m square around the sensor
PICTURED = 3  # retrieved scans pictured per query


def bev_png(points: np.ndarray) -> str:
    """A BEV occupancy picture of a scan (sensor frame, ±40 m) as a PNG data URL."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import image

    xy = points[:, :2]
    keep = np.all(np.abs(xy) < BEV_RANGE, axis=1)
    ij = ((xy[keep] + BEV_RANGE) / (2 * BEV_RANGE) * BEV_PIXELS).astype(int)
    grid = np.zeros((BEV_PIXELS, BEV_PIXELS))
    np.add.at(grid, (BEV_PIXELS - 1 - ij[:, 1], ij[:, 0]), 1.0)
    buf = io.BytesIO()
    image.imsave(buf, np.log1p(grid), cmap="magma", format="png")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _evaluation(folder: Path) -> tuple[Any, dict[str, Any], dict[str, Any]]:
    csv_path = folder / "retrievals.csv"
    try:
        ret, meta = read_csv(csv_path.read_text(encoding="utf-8"), str(csv_path))
        metrics = json.loads((folder / "metrics.json").read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DataError(
            folder,
            f"not a readable evaluation folder ({type(exc).__name__}: {exc})",
            "pass the folder `placecell evaluate` wrote (retrievals.csv, metrics.json)",
        ) from None
    return ret, meta, metrics


def _hits(ret: Any, distance: str) -> dict[str, list[bool]]:
    xy = ret.pose_xy if distance == "pose" else ret.cell_xy
    d = np.linalg.norm(xy[:, 0, :] - ret.true_xy, axis=1)
    d = np.where(np.isfinite(d), d, np.inf)
    return {f"{r:g}": [bool(v) for v in d <= r] for r in RADII}


def page_data(folder: Path, other: Path | None = None, images: bool = True) -> dict[str, Any]:
    """The page's JSON: maps with their database trajectory, queries with their top-K and hits."""
    folder = Path(folder)
    ret, meta, metrics = _evaluation(folder)
    distance = meta.get("distance", "cell")
    hits = _hits(ret, distance)
    queries = []
    for i, token in enumerate(ret.query_token):
        queries.append(
            {
                "token": token,
                "map": ret.map_name[i],
                "set": ret.query_set[i],
                "matched": bool(ret.matched[i]),
                "x": float(ret.true_xy[i, 0]),
                "y": float(ret.true_xy[i, 1]),
                "hit": {r: hits[r][i] for r in hits},
                "top": [
                    {
                        "token": t,
                        "x": float(ret.pose_xy[i, j, 0]),
                        "y": float(ret.pose_xy[i, j, 1]),
                        "distance": float(
                            np.linalg.norm(
                                (ret.pose_xy if distance == "pose" else ret.cell_xy)[i, j]
                                - ret.true_xy[i]
                            )
                        ),
                        "score": float(ret.score[i, j]),
                    }
                    for j, t in enumerate(ret.db_token[i])
                    if t
                ],
            }
        )
    data: dict[str, Any] = {
        "title": str(folder),
        "distance": distance,
        "radii": list(RADII),
        "maps": _trajectories(folder),
        "queries": queries,
        "other": None,
        "images": {},
    }
    if other is not None:
        o_ret, o_meta, _ = _evaluation(Path(other))
        o_hits = _hits(o_ret, o_meta.get("distance", "cell"))
        index = {t: i for i, t in enumerate(o_ret.query_token)}
        for q in queries:
            j = index.get(q["token"])
            q["other_hit"] = None if j is None else {r: o_hits[r][j] for r in o_hits}
        data["other"] = str(other)
    if images:
        data["images"] = _pictures(metrics, queries)
    return data


def _trajectories(folder: Path) -> dict[str, list[list[float]]]:
    try:
        index = PlaceIndex.load(folder / "index")
    except Exception:  # noqa: BLE001 - an evaluation without its index still has the queries
        return {}
    m = index.meta
    out: dict[str, list[list[float]]] = {}
    for name, x, y in zip(m.map, m.x.tolist(), m.y.tolist()):
        out.setdefault(name, []).append([round(x, 2), round(y, 2)])
    return out


def _pictures(metrics: dict[str, Any], queries: list[dict[str, Any]]) -> dict[str, str]:
    """BEV pictures of every query and its first retrieved scans, by token (missing scans are
    left out: the page says "no picture")."""
    root = metrics.get("dataset", {}).get("root")
    if not root or not Path(root).is_dir():
        return {}
    dataset = open_dataset(Path(root))
    by_token = {r.token: r for r in dataset.records}
    wanted = {q["token"] for q in queries} | {
        t["token"] for q in queries for t in q["top"][:PICTURED]
    }
    out = {}
    for token in sorted(wanted):
        rec = by_token.get(token)
        if rec is None:
            continue
        try:
            out[token] = bev_png(dataset.load(rec))
        except ScanError:
            continue
    return out


def render_page(data: dict[str, Any]) -> str:
    template = resources.files("placecell.serve").joinpath("view.html").read_text("utf-8")
    blob = json.dumps(data).replace("</", "<\\/")
    return template.replace("/*DATA*/null", blob)


def write_page(folder: Path, out: Path, other: Path | None = None, images: bool = True) -> Path:
    atomic_write_text(Path(out), render_page(page_data(folder, other, images)))
    return Path(out)


def take_screenshot(page_file: Path, png: Path, chromium: str | None = None) -> Path:
    """A PNG of the page with its first query picked, taken by chromium through Playwright."""
    import shutil

    from playwright.sync_api import sync_playwright

    browser_path = chromium or shutil.which("chromium") or shutil.which("chromium-browser")
    if browser_path is None:
        raise DataError(
            Path("chromium"), "no chromium on PATH", "install it (Debian: apt install chromium)"
        )
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=browser_path, args=["--no-sandbox"])
        page = browser.new_page(viewport={"width": 1400, "height": 820})
        page.goto(Path(page_file).resolve().as_uri())
        items = page.locator("#list li")
        if items.count():
            items.first.click()
        page.screenshot(path=str(png))
        browser.close()
    return Path(png)
