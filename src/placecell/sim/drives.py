"""The survey drives: one log per date, each a continuous drive cut into 20 s scenes.

A log's route is a random walk on the road graph that prefers streets driven before (a Polya
urn over directed roads, so later dates revisit earlier streets, in both directions and in the
lanes used before) and going straight on. The car's speed follows a velocity profile with
acceleration limits, slows for curves, crawls in jams and waits at junctions, so several
keyframes can fall into one 1 m cell. Poses are sampled at the LiDAR's 20 Hz; every tenth is a
keyframe (2 Hz), as in nuScenes. Nothing here casts rays: a plan is cheap, so the paper's
statistics can be computed from poses alone.

>>> from placecell.sim.profiles import get_profile
>>> from placecell.sim.world import World
>>> w = World("singapore-hollandvillage", get_profile("tiny").maps["singapore-hollandvillage"], 0)
>>> logs = plan_drives(w)
>>> logs[0].scenes[0].xyz.shape[1]
3
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from datetime import datetime, timedelta, timezone

import numpy as np

from placecell.sim.body import body_tilt, rotation
from placecell.sim.layouts import DriveStyle
from placecell.sim.roads import arclength, offset_line, point_at, tangents

__all__ = ["ScenePlan", "LogPlan", "plan_drives", "SWEEP_HZ", "KEYFRAME_EVERY"]

SWEEP_HZ = 20.0
KEYFRAME_EVERY = 10  # 20 Hz sweeps, 2 Hz keyframes
PATH_STEP = 0.5
ACCEL, DECEL, LAT_ACCEL = 1.2, 2.0, 1.8
QUEUE_MEAN, QUEUE_SPACING = 1.5, 7.5  # cars queued ahead at a stop, metres per queued car
MAJOR_BIAS = 6.0  # route weight of a major road: brings its share of driving to about 60 %
# With revisits: 40 % of passes pick a lane afresh, and the other direction of a familiar street
# counts half. Set so that the paper protocol's Table 1 keeps about a third of the validation
# queries unmatched, as the paper reports for nuScenes.
REVISIT_SAME_LANE, REVISIT_REVERSE = 0.6, 0.5


@dataclass
class ScenePlan:
    """One scene: every 20 Hz sweep pose; ``key`` marks the keyframes."""

    index: int
    t_us: np.ndarray  # (T,) int64 µs since the epoch
    key: np.ndarray  # (T,) bool
    xyz: np.ndarray  # (T,3) ego position in the map frame
    quat: np.ndarray  # (T,4) ego rotation w, x, y, z
    yaw: np.ndarray  # (T,)
    speed: np.ndarray  # (T,) m/s
    description: str
    seed: int  # entropy for the scene's traffic

    @property
    def n_keyframes(self) -> int:
        return int(self.key.sum())


@dataclass
class LogPlan:
    """One log (one date): its name, version split and scenes in time order."""

    location: str
    index: int  # time order within the map
    date_index: int  # index into World.dates
    logfile: str
    date_captured: str
    split: str  # "trainval" or "test"
    scenes: list[ScenePlan] = field(default_factory=list)

    @property
    def n_keyframes(self) -> int:
        return sum(s.n_keyframes for s in self.scenes)


class _History:
    """How often each directed road and each of its lanes was driven: the urn of the walk."""

    def __init__(self, n_roads: int, max_lanes: int) -> None:
        self.visits = np.zeros((n_roads, 2), dtype=np.float64)
        self.lanes = np.zeros((n_roads, 2, max_lanes), dtype=np.float64)

    def familiarity(self, road: int, direction: int, reverse: float, cap: float) -> float:
        """Visits of a directed road (at most ``cap``, so old streets do not drown newer ones),
        plus ``reverse`` times those of the opposite direction."""
        d = 0 if direction > 0 else 1
        return float(min(self.visits[road, d], cap) + reverse * min(self.visits[road, 1 - d], cap))

    def add(self, road: int, direction: int, lane: int) -> None:
        d = 0 if direction > 0 else 1
        self.visits[road, d] += 1
        self.lanes[road, d, lane] += 1


def _hops_to_familiar(net, hist: _History) -> np.ndarray:
    """Per node, the number of roads to the nearest node on a street driven before (BFS)."""
    hops = np.full(len(net.nodes), np.inf)
    driven = np.flatnonzero(hist.visits.sum(axis=1) > 0)
    frontier = sorted({n for r in driven for n in (net.roads[r].u, net.roads[r].v)})
    hops[frontier] = 0.0
    while frontier:
        nxt = []
        for n in frontier:
            for r, d in net.incident[n]:
                m = net.end_node(r, d)
                if hops[m] > hops[n] + 1:
                    hops[m] = hops[n] + 1
                    nxt.append(m)
        frontier = nxt
    return np.where(np.isfinite(hops), hops, 0.0)


def _choose_next(
    world,
    node: int,
    came: tuple[int, int] | None,
    hist: _History,
    hops: np.ndarray,
    explore: float,
    rng: np.random.Generator,
) -> tuple[int, int]:
    """The next directed road at a junction: straight on, familiar, and (off the familiar
    streets) heading back towards them are preferred."""
    net, style = world.network, _style(world)
    options = net.outgoing(node)
    if came is not None and len(options) > 1:
        options = [o for o in options if o[0] != came[0]] or options
    weights = np.ones(len(options))
    if came is not None:
        turns = np.array([net.turn_angle(came[0], came[1], r, d) for r, d in options])
        weights *= np.exp(style.straight * np.cos(turns))
    if world.realism.revisits:  # arterials carry most of a city's driving
        weights *= np.array([MAJOR_BIAS if net.roads[r].major else 1.0 for r, _ in options])
    if rng.random() >= explore:
        weights *= 1.0 + style.revisit * np.array(
            [hist.familiarity(r, d, style.reverse, style.cap) for r, d in options]
        )
        weights *= np.exp(-style.homing * hops[[net.end_node(r, d) for r, d in options]])
    return options[int(rng.choice(len(options), p=weights / weights.sum()))]


def _style(world) -> DriveStyle:
    """The map's driving style; with the ``revisits`` effect a later pass often takes another
    lane, and a street driven one way draws the car back the other way too."""
    style = world.layout.drive
    if world.realism.revisits:
        return replace(style, same_lane=REVISIT_SAME_LANE, reverse=REVISIT_REVERSE)
    return style


def _choose_lane(world, road: int, direction: int, hist: _History, rng: np.random.Generator) -> int:
    lanes = world.network.roads[road].lanes
    used = hist.lanes[road, 0 if direction > 0 else 1, :lanes]
    if lanes > 1 and used.sum() > 0 and rng.random() < _style(world).same_lane:
        return int(np.argmax(used))
    return int(rng.integers(lanes))


def _start(world, hist: _History, rng: np.random.Generator) -> tuple[int, int]:
    """The first directed road of a log: a familiar one with probability ``home_bias``."""
    style = _style(world)
    capped = np.minimum(hist.visits, style.cap)
    familiar = (capped + style.reverse * capped[:, ::-1]).ravel()
    if familiar.sum() > 0 and rng.random() < style.home_bias:
        k = int(rng.choice(familiar.size, p=familiar / familiar.sum()))
        return k // 2, (1 if k % 2 == 0 else -1)
    return int(rng.integers(len(world.network.roads))), int(rng.choice([-1, 1]))


@dataclass
class _Path:
    line: np.ndarray  # (M,2) resampled every PATH_STEP
    vmax: np.ndarray  # (M,) speed limit per vertex
    stops: list[tuple[int, float]]  # (vertex, dwell seconds)
    legs: list[tuple[int, int, int, int]]  # (first vertex, road, direction, lane)


def _build_path(
    world,
    length: float,
    hist: _History,
    explore: float,
    rng: np.random.Generator,
    jam_factor: float,
) -> _Path:
    """Walk the graph until ``length`` metres: lanes joined by junction connectors."""
    net, style = world.network, _style(world)
    road, direction = _start(world, hist, rng)
    hops = _hops_to_familiar(net, hist)
    pieces, meta, total, came = [], [], 0.0, None
    while total < length:
        lane = _choose_lane(world, road, direction, hist, rng)
        line = net.lane_line(road, direction, lane)
        if pieces:
            prev = pieces[-1]
            t_in, t_out = tangents(prev)[-1], tangents(line)[0]
            pieces.append(net.connector(prev[-1], t_in, line[0], t_out))
            meta.append(None)
        pieces.append(line)
        r = net.roads[road]
        speed = (style.speed_major if r.major else style.speed_minor) * rng.uniform(0.85, 1.15)
        if rng.random() < style.jam_prob:
            speed *= jam_factor
        end = net.end_node(road, direction)
        stop = len(net.incident[end]) > 2 and rng.random() < style.stop_prob
        meta.append((road, direction, lane, speed, stop))
        total += float(arclength(line)[-1])
        came = (road, direction)
        road, direction = _choose_next(world, end, came, hist, hops, explore, rng)
    return _assemble(pieces, meta, style, rng, world.realism.revisits)


def _assemble(
    pieces: list[np.ndarray], meta: list, style, rng: np.random.Generator, queue: bool = False
) -> _Path:
    """Concatenate the pieces, add the in-lane wander, and mark speed limits and stops."""
    raw = np.vstack(pieces)
    owner = np.concatenate([np.full(len(p), k) for k, p in enumerate(pieces)])
    cum = arclength(raw)
    keep = np.concatenate([[True], np.diff(cum) > 1e-6])
    raw, owner, cum = raw[keep], owner[keep], cum[keep]
    s = np.arange(0.0, cum[-1], PATH_STEP)
    line = point_at(raw, s, cum)
    idx = owner[np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(owner) - 1)]
    lam = rng.uniform(40.0, 250.0, 3)
    wander = style.lateral * (
        rng.normal(0.0, 0.6)
        + sum(0.45 * np.sin(2 * np.pi * s / l + rng.uniform(0, 2 * np.pi)) for l in lam)
    )
    line = offset_line(line, wander)
    heading = np.unwrap(np.arctan2(*np.gradient(line, axis=0).T[::-1]))
    curv = np.abs(np.gradient(heading)) / PATH_STEP
    vmax = np.sqrt(LAT_ACCEL / np.maximum(curv, 1e-4))
    stops, legs = [], []
    for k, m in enumerate(meta):
        verts = np.flatnonzero(idx == k)
        if m is None or not len(verts):
            if m is None and len(verts):  # connector: take the slower neighbour limit
                vmax[verts] = np.minimum(
                    vmax[verts],
                    0.8
                    * min(meta[k - 1][3], meta[k + 1][3] if k + 1 < len(meta) else meta[k - 1][3]),
                )
            continue
        road, direction, lane, speed, stop = m
        vmax[verts] = np.minimum(vmax[verts], speed)
        legs.append((int(verts[0]), road, direction, lane))
        if stop and k + 1 < len(meta):
            dwell = style.dwell[0] + rng.exponential(style.dwell[1])
            at = int(verts[-1])
            if queue:  # behind the cars already waiting at the stop line
                back = int(rng.poisson(QUEUE_MEAN) * QUEUE_SPACING / PATH_STEP)
                at = max(at - back, int(verts[0]))
            stops.append((at, float(dwell)))
    return _Path(line, vmax, stops, legs)


def _timing(path: _Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Knots (time, arclength, speed) of the drive: forward/backward passes of the speed profile."""
    v = path.vmax.copy()
    v[0] = 0.0
    stop_at = dict(path.stops)
    for i in stop_at:
        v[i] = 0.0
    # v_i^2 <= v_j^2 + 2 a (i - j) ds for every j before i (accelerating) and after i (braking):
    # both recurrences are running minima once the linear term is taken out.
    i = np.arange(len(v))
    a_step, d_step = 2 * ACCEL * PATH_STEP, 2 * DECEL * PATH_STEP
    u = a_step * i + np.minimum.accumulate(v**2 - a_step * i)
    u = np.minimum(u, -d_step * i + np.minimum.accumulate((u + d_step * i)[::-1])[::-1])
    v = np.sqrt(np.maximum(u, 0.0))
    dwell = np.zeros(len(v))
    for k, d in stop_at.items():
        dwell[k] = d
    move = np.concatenate([[0.0], np.cumsum(PATH_STEP / np.maximum(0.5 * (v[1:] + v[:-1]), 0.05))])
    arrive = move + np.concatenate([[0.0], np.cumsum(dwell)[:-1]])
    stopped = dwell > 0
    s = i * PATH_STEP
    t = np.concatenate([arrive, arrive[stopped] + dwell[stopped]])  # a stop: arrive, then leave
    order = np.argsort(t, kind="stable")
    return (
        t[order],
        np.concatenate([s, s[stopped]])[order],
        np.concatenate([v, np.zeros(stopped.sum())])[order],
    )


def _describe(speed: np.ndarray, yaw: np.ndarray, slope: np.ndarray) -> str:
    """A nuScenes-style scene description from what the ego did (waits, turns, hills)."""
    words = []
    if (speed < 0.2).mean() > 0.2:
        words.append("wait at intersection")
    elif np.median(speed) < 3.0:
        words.append("slow traffic")
    turn = float(np.unwrap(yaw)[-1] - np.unwrap(yaw)[0])
    if abs(turn) > 1.0:
        words.append("turn left" if turn > 0 else "turn right")
    elif abs(turn) < 0.2 and speed.mean() > 3.0:
        words.append("straight road")
    if np.abs(slope).max() > 0.04:
        words.append("uphill" if slope.mean() > 0 else "downhill")
    words += ["parked cars", "peds"]
    text = ", ".join(words)
    return text[0].upper() + text[1:]


def _log_name(world, date_index: int, rng: np.random.Generator) -> tuple[str, int]:
    """nuScenes log file name (vehicle-date-time±tz) and its start time in µs since the epoch."""
    lay = world.layout
    day = world.dates[date_index]
    local = datetime(day.year, day.month, day.day, 8, 0, 0) + timedelta(
        seconds=int(rng.integers(0, 10 * 3600))
    )
    tz = timezone(timedelta(hours=lay.utc_offset_h))
    start = local.replace(tzinfo=tz)
    name = f"{lay.vehicle_prefix}-{local:%Y-%m-%d-%H-%M-%S}{lay.utc_offset_h * 100:+05d}"
    return name, int(start.timestamp()) * 1_000_000


def _scene(
    world,
    path: _Path,
    knots,
    t_start: float,
    n_key: int,
    log_us: int,
    index: int,
    rng: np.random.Generator,
) -> ScenePlan:
    t_knots, s_knots, v_knots = knots
    n = n_key * KEYFRAME_EVERY
    t = t_start + np.arange(n) / SWEEP_HZ
    s = np.interp(t, t_knots, s_knots)
    xy = point_at(path.line, s, np.arange(len(path.line)) * PATH_STEP)
    ahead = point_at(path.line, s + 1.0, np.arange(len(path.line)) * PATH_STEP)
    behind = point_at(path.line, s - 1.0, np.arange(len(path.line)) * PATH_STEP)
    fwd = ahead - behind
    fwd /= np.maximum(np.linalg.norm(fwd, axis=1, keepdims=True), 1e-9)
    yaw = np.arctan2(fwd[:, 1], fwd[:, 0])
    xyz = np.column_stack([xy, world.terrain.height(xy)])
    jitter = rng.integers(-300, 301, n)
    t_us = log_us + np.rint(t * 1e6).astype(np.int64) + jitter
    key = np.arange(n) % KEYFRAME_EVERY == 0
    speed = np.interp(t, t_knots, v_knots)
    slope = np.einsum("ij,ij->i", world.terrain.gradient(xy), fwd)
    tilt = body_tilt(world, speed, yaw, SWEEP_HZ) if world.realism.pitch_roll else None
    return ScenePlan(
        index,
        t_us,
        key,
        xyz,
        rotation(world, xy, fwd, tilt),
        yaw,
        speed,
        _describe(speed, yaw, slope),
        int(rng.integers(2**62)),
    )


def plan_drives(world) -> list[LogPlan]:
    """All logs of one map in time order, each with its scenes' 20 Hz poses.

    Uses ``world.profile`` (log counts, scenes per log) and ``world.layout.drive`` (behaviour);
    the random stream is the world's drive stream, so the same seed gives the same plan.
    """
    prof, style = world.profile, _style(world)
    rng = world.rng("drives")
    n_logs = len(world.dates)
    hist = _History(len(world.network.roads), max(r.lanes for r in world.network.roads))
    test = _test_logs(n_logs, prof.test_logs, rng)
    logs = []
    for li in range(n_logs):
        n_scenes = int(rng.integers(prof.scenes_per_log[0], prof.scenes_per_log[1] + 1))
        n_keys = [int(rng.choice(prof.keyframes_per_scene)) for _ in range(n_scenes)]
        gaps = rng.uniform(*style.scene_gap, n_scenes)
        duration = float(sum(n_keys) / 2.0 + gaps.sum())
        length = duration * style.speed_major * 1.2 + 50.0
        explore = float(np.interp(li, [0, max(n_logs - 1, 1)], style.explore))
        path = _build_path(world, length, hist, explore, rng, rng.uniform(0.15, 0.4))
        knots = _timing(path)
        name, log_us = _log_name(world, li, rng)
        log = LogPlan(
            world.location, li, li, name, str(world.dates[li]), "test" if li in test else "trainval"
        )
        t = float(rng.uniform(0.0, 10.0))
        for si in range(n_scenes):
            log.scenes.append(_scene(world, path, knots, t, n_keys[si], log_us, si, rng))
            t += n_keys[si] / 2.0 + gaps[si]
        driven = float(np.interp(t, knots[0], knots[1]))
        for first, road, direction, lane in path.legs:
            if first * PATH_STEP <= driven:
                hist.add(road, direction, lane)
        logs.append(log)
    return logs


def _test_logs(n_logs: int, n_test: int, rng: np.random.Generator) -> set[int]:
    """Which logs go to v1.0-test: spread over the dates, never the first or the last, so the
    test set overlaps the trainval period in time as in nuScenes."""
    if n_test <= 0:
        return set()
    inner = np.arange(1, n_logs - 1)
    if n_test > len(inner):
        raise ValueError(f"{n_test} test logs need at least {n_test + 2} logs, got {n_logs}")
    return {int(i) for i in rng.choice(inner, size=n_test, replace=False)}
