"""The realism study's table (``realism.md``) and pictures: one place on two dates, in the clean
and in the street world, as bird's-eye views and as range images.

The pictures re-cast the sensor at two keyframes of the street world that lie within 2 m of each
other on different dates, once with the street world's effects (and its traffic) and once in
the clean world at the very same poses (no traffic, none of the effects).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from placecell.sim.drives import plan_drives
from placecell.sim.profiles import get_profile
from placecell.sim.realism import Realism
from placecell.sim.render import DateSensor
from placecell.sim.traffic import SceneTraffic
from placecell.sim.world import World
from placecell.studies.realism import OBJECTIVES, PROTOCOLS, RADII, all_key
from placecell.tables import fmt, markdown_table

__all__ = ["realism_table", "revisits_table", "training_lines", "write_realism", "place_pictures"]


def realism_table(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """One row per variant and method: Recall@1 at 2, 9 and 18 m under each protocol (mean over
    maps), then at the goals' 9 m over all queries, each once."""
    columns = ["world", "method", "points / sweep", "boxes / keyframe", "paper: unmatched val"]
    columns += [f"{p} R@1 {r:g} m" for p in PROTOCOLS for r in RADII]
    columns += [f"{p} R@1 9 m, all queries" for p in PROTOCOLS]
    rows = []
    for name, row in result.get("variants", {}).items():
        world = row.get("world", {})
        methods = {"Scan Context": row.get("scan_context", {})}
        for objective in OBJECTIVES:
            if objective in row.get("models", {}):
                methods[f"lite, {objective}"] = row["models"][objective]
        for k, (method, scores) in enumerate(methods.items()):
            cells = [fmt(scores.get(p, {}).get(f"{r:g}")) for p in PROTOCOLS for r in RADII]
            cells += [fmt(scores.get(p, {}).get(all_key(9.0))) for p in PROTOCOLS]
            t1 = row.get("table1", {})
            first = [
                name,
                method,
                str(world.get("points_per_sweep", "–")),
                str(world.get("boxes_per_keyframe", "–")),
                f"{t1['val_unmatched_share']:.2f} of {t1['val_queries']}" if t1 else "–",
            ]
            rows.append((first if k == 0 else ["", method, "", "", ""]) + cells)
    return columns, rows


def revisits_table(result: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """Scan Context's Recall@1 at 9 m under autoplace, by revisit kind: street against clean
    (every variant's breakdown is in ``realism.json``)."""
    shown = [n for n in ("street", "clean") if n in result.get("variants", {})]
    names = [
        n for n in shown or result.get("variants", {}) if result["variants"][n].get("revisits")
    ]
    columns = ["nearest database frame", "direction"]
    columns += [f"{n}: queries (share)" for n in names] + [f"{n}: R@1 9 m" for n in names]
    base = result["variants"][names[0]]["revisits"] if names else []
    rows = []
    for k, cell in enumerate(base):
        per = [result["variants"][n]["revisits"][k] for n in names]
        rows.append(
            [f"{cell['offset_m']} m", cell["direction"]]
            + [f"{p['queries']} ({p['share']:.2f})" for p in per]
            + [fmt(p["recall_9m"]) for p in per]
        )
    return columns, rows


def training_lines(result: dict[str, Any]) -> list[str]:
    """How far each model run trained: its mean training loss epoch by epoch (a fixed budget is
    not a plateau, so the reader sees where each run stopped)."""
    lines = []
    for name, row in result.get("variants", {}).items():
        for objective, protocols in row.get("models", {}).items():
            for protocol, scores in protocols.items():
                losses = scores.get("loss_by_epoch", [])
                if losses:
                    curve = " → ".join(f"{x:.3f}" for x in losses)
                    lines.append(f"- {name}, lite {objective}, {protocol}: loss by epoch {curve}")
    if not lines:
        return []
    return ["How far the model runs trained (mean training loss of each epoch):", "", *lines, ""]


def write_realism(result: dict[str, Any], out: Path) -> Path:
    """``realism.md``: the table, the command, the machine and what each variant is."""
    columns, rows = realism_table(result)
    machine = result.get("machine", {})
    lines = [
        "# Realism: what each street effect costs",
        "",
        f"World profile `{result.get('profile')}`, seed {result.get('seed')}; "
        f"{result.get('query_set')} queries, Recall@1 by exact pose, mean over maps (the last "
        "two columns: over all queries, each once). "
        "`no-X` is the street world without effect X. Models (where a row has them): the lite "
        f"config, `{' '.join(result.get('model_overrides', []))}`, scored on `last.pt`.",
        "",
        *markdown_table(columns, rows),
        "",
        "Scan Context under autoplace by the kind of revisit: the distance from each validation "
        "query to its nearest database frame, and whether that frame faced the same way.",
        "",
        *markdown_table(*revisits_table(result)),
        "",
        *training_lines(result),
        f"Command: `{result.get('command', '')}`. Machine: {machine.get('cpu', '?')}, "
        f"{machine.get('cores', '?')} cores, placecell {result.get('placecell_version')}, "
        f"commit {str(machine.get('git_commit'))[:10]}.",
        "",
    ]
    path = Path(out) / "realism.md"
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines))
    tmp.replace(path)
    return path


def _same_place(world: World) -> tuple[tuple, tuple]:
    """Two keyframes (log, scene, sweep) of different dates within 2 m of each other."""
    logs = plan_drives(world)
    keys = [
        (li, si, int(k), s.xyz[k, :2])
        for li, log in enumerate(logs)
        for si, s in enumerate(log.scenes)
        for k in np.flatnonzero(s.key)
    ]
    xy = np.array([k[3] for k in keys])
    for a, (li, *_, p) in enumerate(keys):
        d = np.linalg.norm(xy - p, axis=1)
        for b in np.flatnonzero(d < 2.0):
            if keys[b][0] != li:
                return (logs, keys[a][:3]), (logs, keys[b][:3])
    raise ValueError(f"{world.location}: no place driven on two dates")


def place_pictures(
    out: Path, profile: str = "small", seed: int = 0, location: str = "boston-seaport"
) -> list[Path]:
    """``realism-bev.png`` and ``realism-range.png``: one place on two dates, clean and street."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mp = get_profile(profile).maps[location]
    street = World(location, mp, seed, Realism.preset("street"))
    clean = World(location, mp, seed, Realism.preset("clean"))
    n_az = get_profile(profile).n_azimuth
    scans = {}
    for which, (logs, (li, si, k)) in zip(("date A", "date B"), _same_place(street)):
        log, scene = logs[li], logs[li].scenes[si]
        for name, world in (("clean", clean), ("street", street)):
            traffic = SceneTraffic(world, scene) if name == "street" else None
            pts, _, _ = DateSensor(world, log.date_index, n_az).sweep(scene, traffic, k, log.index)
            scans[(name, which)] = (pts, log.date_captured)
    paths = []
    fig, axes = plt.subplots(2, 2, figsize=(11, 11))
    for ax, ((name, which), (pts, day)) in zip(axes.ravel(), scans.items()):
        near = np.abs(pts[:, :2]).max(axis=1) < 40.0
        ax.scatter(
            pts[near, 0], pts[near, 1], s=0.2, c=pts[near, 2], cmap="viridis", vmin=-2, vmax=6
        )
        ax.set_title(f"{name}, {which} ({day}): {len(pts):,} points")
        ax.set_aspect("equal")
        ax.set_xlim(-40, 40)
        ax.set_ylim(-40, 40)
    fig.suptitle(f"{location}: one place on two dates, bird's-eye view (colour: height, m)")
    fig.tight_layout()
    paths.append(Path(out) / "realism-bev.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)
    fig, axes = plt.subplots(4, 1, figsize=(14, 7))
    for ax, ((name, which), (pts, _)) in zip(axes, scans.items()):
        image = np.full((32, n_az), np.nan)
        az = np.arctan2(pts[:, 1], pts[:, 0])
        col = ((az + np.pi) / (2 * np.pi) * n_az).astype(int) % n_az
        image[31 - pts[:, 4].astype(int), col] = np.linalg.norm(pts[:, :3], axis=1)
        ax.imshow(image, aspect="auto", cmap="magma_r", vmin=0, vmax=50, interpolation="nearest")
        ax.set_ylabel(f"{name}\n{which}")
        ax.set_xticks([])
        ax.set_yticks([])
    fig.suptitle("range images (32 rings x azimuth; dark = near, white = no return)")
    fig.tight_layout()
    paths.append(Path(out) / "realism-range.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)
    return paths
