"""Evaluation figures drawn from a
:class:`~placecell.evaluation.metrics.Retrievals` table (PNG, matplotlib Agg).

An evaluation's figure is one query set, one line per map: recall against K, recall against the
radius, and the precision–recall curve of the top-1 retrieval over the score threshold. A study's
figure (:func:`recall_vs_time`, :func:`recall_vs_radius_methods`, :func:`precision_recall_methods`)
is one line per method. Files are written atomically.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from placecell.evaluation import metrics as M
from placecell.evaluation.pr import f1_max, pr_curve
from placecell.runs import atomic_write_bytes


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=110)
    return plt, fig, ax


def _save(plt, fig, ax, path: Path) -> Path:
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")
    else:
        ax.text(0.5, 0.5, "no queries to plot", ha="center", va="center", transform=ax.transAxes)
    fig.tight_layout()
    return save_figure(plt, fig, path)


def save_figure(plt, fig, path: Path) -> Path:
    """Render ``fig`` to PNG in memory, close it, write the file atomically; returns ``path``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return path


def _by_map(ret: M.Retrievals, matched_only: bool = True):
    for name in sorted(set(ret.map_name)):
        mask = np.array([m == name for m in ret.map_name])
        if matched_only:
            mask &= ret.matched.astype(bool)
        if mask.any():
            yield name, ret.subset(mask)


def recall_vs_k(
    ret: M.Retrievals, path: Path, radius: float, distance: str = "cell", title: str = ""
) -> Path:
    """Recall@K for K = 1 .. K_max at one radius, per map."""
    plt, fig, ax = _figure()
    for name, sub in _by_map(ret):
        ks = np.arange(1, sub.score.shape[1] + 1)
        ax.plot(ks, M.recall_curve(sub.dist(distance), ks, radius), label=f"{name} (n={len(sub)})")
    ax.set_xscale("log")
    ax.set_xlabel("K (retrieved database scans)")
    ax.set_ylabel(f"Recall@K within {radius:g} m")
    ax.set_ylim(0, 1.02)
    ax.set_title(title or f"Recall vs K ({distance} distance)")
    return _save(plt, fig, ax, path)


def recall_vs_radius(
    ret: M.Retrievals,
    path: Path,
    k: int = 1,
    distance: str = "cell",
    title: str = "",
    max_radius: float = 30.0,
) -> Path:
    """Recall@k against the match radius (0.5 m to ``max_radius``), per map; reported radii
    dotted."""
    plt, fig, ax = _figure()
    radii = np.linspace(0.5, max_radius, 60)
    for name, sub in _by_map(ret):
        dist = sub.dist(distance)
        ax.plot(radii, [M.recall(dist, k, r) for r in radii], label=f"{name} (n={len(sub)})")
    for r in ret.radii:
        ax.axvline(r, color="grey", linestyle=":", linewidth=0.8)
    ax.set_xlabel("match radius R (m)")
    ax.set_ylabel(f"Recall@{k}")
    ax.set_ylim(0, 1.02)
    ax.set_title(title or f"Recall@{k} vs radius ({distance} distance)")
    return _save(plt, fig, ax, path)


def precision_recall(
    ret: M.Retrievals, path: Path, radius: float, distance: str = "cell", title: str = ""
) -> Path:
    """Precision–recall of the top-1 retrieval over the score threshold, matched and unmatched
    queries."""
    plt, fig, ax = _figure()
    for name, sub in _by_map(ret, matched_only=False):
        inputs = sub.top1_pr_inputs(radius, distance)
        curve, best = pr_curve(*inputs), f1_max(*inputs)
        ax.plot(
            curve["recall"],
            curve["precision"],
            marker=".",
            markersize=3,
            label=f"{name} (F1max {best['f1max']:.2f})",
        )
    return _save_pr(plt, fig, ax, path, title or f"Precision-recall of top-1 within {radius:g} m")


def _save_pr(plt, fig, ax, path: Path, title: str) -> Path:
    ax.set_xlabel("recall")
    ax.set_ylabel("precision")
    ax.set_xlim(0, 1.02)
    ax.set_ylim(0, 1.02)
    ax.set_title(title)
    return _save(plt, fig, ax, path)


def _colour(i: int) -> str:
    return f"C{i % 10}"


def recall_vs_time(
    curves: dict[str, list[list[tuple[float, float | None]]]],
    path: Path,
    ylabel: str,
    title: str = "",
) -> Path:
    """Recall against training seconds: per method a faint line per seed and the mean over seeds in
    bold.

    ``curves``: method → per seed a list of (training seconds, recall). Seeds with as many points
    (snapshots at the same steps) are averaged point by point, time and recall; otherwise the mean
    is taken on a common time grid (linear interpolation) over the span every seed covers.
    """
    plt, fig, ax = _figure()
    for i, (method, seeds) in enumerate(curves.items()):
        seeds = [sorted((t, v) for t, v in s if v is not None) for s in seeds]
        seeds = [s for s in seeds if s]
        for s in seeds:
            ax.plot(
                [t for t, _ in s],
                [v for _, v in s],
                color=_colour(i),
                alpha=0.25,
                linewidth=0.8,
                marker=".",
            )
        if not seeds:
            continue
        if len({len(s) for s in seeds}) == 1:  # the same snapshot steps: average point by point
            grid, mean = (
                np.mean([[t for t, _ in s] for s in seeds], axis=0),
                np.mean([[v for _, v in s] for s in seeds], axis=0),
            )
        else:
            lo, hi = max(s[0][0] for s in seeds), min(s[-1][0] for s in seeds)
            grid = np.linspace(lo, hi, 50) if hi > lo else np.array([hi])
            mean = np.mean(
                [np.interp(grid, [t for t, _ in s], [v for _, v in s]) for s in seeds], axis=0
            )
        ax.plot(grid, mean, color=_colour(i), linewidth=2, label=f"{method} (mean of {len(seeds)})")
    ax.set_xlabel("training time (s, training loop only)")
    ax.set_ylabel(ylabel)
    ax.set_ylim(0, 1.02)
    ax.set_title(title or f"{ylabel} vs training time")
    return _save(plt, fig, ax, path)


def recall_vs_radius_methods(
    curves: dict[str, list[float | None]],
    radii: list[float],
    path: Path,
    marks: Sequence[float] = (),
    title: str = "",
) -> Path:
    """Recall@1 against the match radius, one line per method; the tabulated radii dotted."""
    plt, fig, ax = _figure()
    for i, (method, values) in enumerate(curves.items()):
        pts = [(r, v) for r, v in zip(radii, values) if v is not None]
        if pts:
            ax.plot([r for r, _ in pts], [v for _, v in pts], color=_colour(i), label=method)
    for r in marks:
        ax.axvline(r, color="grey", linestyle=":", linewidth=0.8)
    ax.set_xlabel("match radius R (m)")
    ax.set_ylabel("Recall@1 (mean over maps)")
    ax.set_ylim(0, 1.02)
    ax.set_title(title or "Recall@1 vs match radius")
    return _save(plt, fig, ax, path)


def precision_recall_methods(
    curves: dict[str, dict], path: Path, radius: float, title: str = ""
) -> Path:
    """Precision–recall of the top-1, one line per method (``curves``: method → precision, recall,
    f1max, n_queries)."""
    plt, fig, ax = _figure()
    for i, (method, c) in enumerate(curves.items()):
        ax.plot(
            c["recall"],
            c["precision"],
            color=_colour(i),
            marker=".",
            markersize=2,
            label=f"{method} (F1max {c['f1max']:.2f}, n={c['n_queries']})",
        )
    return _save_pr(
        plt,
        fig,
        ax,
        path,
        title or f"Precision-recall of top-1 within {radius:g} m, all maps pooled",
    )
