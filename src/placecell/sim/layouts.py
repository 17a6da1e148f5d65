"""What makes each simulated nuScenes location itself: street pattern, buildings, terrain, dates
and how the survey car was driven there.

The four layouts differ in the ways that matter for place recognition: Boston Seaport is a
rotated grid of long, repetitive streets with tall buildings and little terrain; One North has
curving roads over hills with offices set back behind greenery; Queenstown mixes housing slabs
and shops on moderately hilly, bent streets; Holland Village is a small village of shophouses.
The :class:`DriveStyle` knobs (revisits, stops, speeds) are tuned so that the paper protocol's
statistics (Table 1: about a third of validation queries unmatched, about half as many classes
as training scans) come out of the simulated drives.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from datetime import date

__all__ = ["Layout", "DriveStyle", "LAYOUTS", "LOCATIONS"]


@dataclass(frozen=True)
class DriveStyle:
    """How the survey car behaves on one map (all speeds m/s, times s).

    Route choice is a Polya urn: a street driven n times before weighs ``1 + revisit * min(n, cap)``
    (a drive the other way counts ``reverse``; the cap keeps the statistics alike for few and
    many logs), times ``exp(straight * cos(turn))``, times
    ``exp(-homing * roads back to the familiar streets)``. ``explore`` is the chance that a
    junction ignores that history, on the first and on the last log (a survey covers new ground
    early and repeats itself later); ``home_bias`` the chance that a log starts on a street
    driven before (the depot area). ``stop_prob`` is the chance to wait at a junction, ``dwell``
    the (min, mean extra) wait, ``jam_prob`` the chance that a street is crawled in slow traffic.
    ``lateral`` is the sigma (m) of the wander inside the lane, ``same_lane`` the chance to take
    the lane used most before, ``scene_gap`` the undriven seconds between two scenes of a log.
    """

    speed_major: float = 5.0
    speed_minor: float = 4.0
    revisit: float = 50.0
    cap: float = 2.0
    reverse: float = 0.08
    homing: float = 1.0
    explore: tuple[float, float] = (0.05, 0.02)
    straight: float = 1.5
    stop_prob: float = 0.5
    dwell: tuple[float, float] = (2.0, 8.0)
    jam_prob: float = 0.02
    lateral: float = 0.16
    same_lane: float = 0.9
    scene_gap: tuple[float, float] = (1.0, 20.0)
    home_bias: float = 1.0


@dataclass(frozen=True)
class Layout:
    """Generator parameters of one location (lengths in metres).

    Streets: a grid of blocks (``blocks_x``/``blocks_y`` are the block lengths drawn from),
    rotated by ``rotation_deg``, nodes jittered by ``jitter``, edges bent by ``curvature``, a
    share ``removal`` of the non-tree edges dropped; every ``major_every``-th grid line is a
    major road with ``major_lanes`` lanes per direction. ``drive_side`` is +1 for right-hand
    traffic (Boston) and -1 for left-hand traffic (Singapore).
    """

    location: str
    vehicle_prefix: str
    utc_offset_h: int
    first_date: date
    last_date: date
    blocks_x: tuple[float, ...]
    blocks_y: tuple[float, ...]
    rotation_deg: float
    jitter: float
    curvature: float
    removal: float
    major_every: int
    drive_side: int
    major_lanes: int = 2
    lane_width: float = 3.4
    sidewalk: float = 3.0
    parking_prob: float = 0.4
    terrain_amp: float = 1.0
    terrain_wavelength: tuple[float, float] = (300.0, 900.0)
    ground: str = "paved"
    styles: tuple[str, ...] = ()
    style_repeat: float = 0.6
    storeys_scale: float = 1.0
    setback: tuple[float, float] = (0.5, 2.0)
    frontage_fill: float = 0.85
    tree_street_prob: float = 0.3
    tree_spacing: float = 12.0
    park_trees_per_ha: float = 2.0
    fence_prob: float = 0.1
    new_building_share: float = 0.04
    demolish_share: float = 0.03
    parked_occupancy: float = 0.55
    drive: DriveStyle = field(default_factory=DriveStyle)


LAYOUTS: dict[str, Layout] = {
    "boston-seaport": Layout(
        location="boston-seaport",
        vehicle_prefix="n008",
        utc_offset_h=-4,
        first_date=date(2018, 5, 21),
        last_date=date(2018, 9, 18),
        blocks_x=(70.0, 70.0, 90.0),
        blocks_y=(140.0, 160.0, 160.0),
        rotation_deg=22.0,
        jitter=0.0,
        curvature=0.0,
        removal=0.04,
        major_every=2,
        drive_side=1,
        major_lanes=2,
        sidewalk=3.5,
        parking_prob=0.5,
        terrain_amp=1.2,
        terrain_wavelength=(500.0, 1500.0),
        ground="paved",
        styles=("tower", "podium", "office", "warehouse", "brick_row", "lshape"),
        style_repeat=0.7,
        storeys_scale=1.3,
        setback=(0.0, 1.5),
        frontage_fill=0.92,
        tree_street_prob=0.25,
        tree_spacing=14.0,
        park_trees_per_ha=1.0,
        fence_prob=0.08,
        parked_occupancy=0.6,
        drive=DriveStyle(straight=2.5),
    ),
    "singapore-onenorth": Layout(
        location="singapore-onenorth",
        vehicle_prefix="n015",
        utc_offset_h=8,
        first_date=date(2018, 7, 11),
        last_date=date(2018, 11, 21),
        blocks_x=(150.0, 180.0, 210.0),
        blocks_y=(140.0, 170.0, 200.0),
        rotation_deg=-8.0,
        jitter=30.0,
        curvature=38.0,
        removal=0.22,
        major_every=3,
        drive_side=-1,
        major_lanes=2,
        sidewalk=2.5,
        parking_prob=0.15,
        terrain_amp=9.0,
        terrain_wavelength=(350.0, 900.0),
        ground="grass",
        styles=("office", "glass_block", "podium", "lab", "lshape"),
        style_repeat=0.6,
        storeys_scale=1.0,
        setback=(5.0, 14.0),
        frontage_fill=0.7,
        tree_street_prob=0.7,
        tree_spacing=11.0,
        park_trees_per_ha=8.0,
        fence_prob=0.15,
        parked_occupancy=0.35,
        drive=DriveStyle(
            speed_major=8.0,
            speed_minor=6.4,
            explore=(0.15, 0.02),
            reverse=0.03,
            stop_prob=0.1,
            jam_prob=0.1,
        ),
    ),
    "singapore-queenstown": Layout(
        location="singapore-queenstown",
        vehicle_prefix="n015",
        utc_offset_h=8,
        first_date=date(2018, 7, 24),
        last_date=date(2018, 11, 14),
        blocks_x=(100.0, 120.0, 140.0),
        blocks_y=(90.0, 110.0, 130.0),
        rotation_deg=35.0,
        jitter=14.0,
        curvature=16.0,
        removal=0.15,
        major_every=3,
        drive_side=-1,
        major_lanes=2,
        sidewalk=2.5,
        parking_prob=0.35,
        terrain_amp=5.0,
        terrain_wavelength=(300.0, 800.0),
        ground="grass",
        styles=("slab", "slab", "shophouse", "podium", "lshape", "office"),
        style_repeat=0.75,
        storeys_scale=1.0,
        setback=(3.0, 9.0),
        frontage_fill=0.8,
        tree_street_prob=0.55,
        tree_spacing=12.0,
        park_trees_per_ha=6.0,
        fence_prob=0.12,
        parked_occupancy=0.5,
        drive=DriveStyle(cap=3.0, lateral=0.2, stop_prob=0.3),
    ),
    "singapore-hollandvillage": Layout(
        location="singapore-hollandvillage",
        vehicle_prefix="n015",
        utc_offset_h=8,
        first_date=date(2018, 7, 26),
        last_date=date(2018, 10, 24),
        blocks_x=(55.0, 65.0, 80.0),
        blocks_y=(50.0, 60.0, 75.0),
        rotation_deg=12.0,
        jitter=8.0,
        curvature=9.0,
        removal=0.2,
        major_every=4,
        drive_side=-1,
        major_lanes=1,
        sidewalk=2.0,
        parking_prob=0.6,
        terrain_amp=3.0,
        terrain_wavelength=(200.0, 500.0),
        ground="grass",
        styles=("shophouse", "shophouse", "bungalow", "brick_row", "lshape"),
        style_repeat=0.8,
        storeys_scale=0.8,
        setback=(0.5, 4.0),
        frontage_fill=0.85,
        tree_street_prob=0.6,
        tree_spacing=10.0,
        park_trees_per_ha=10.0,
        fence_prob=0.35,
        parked_occupancy=0.65,
        drive=DriveStyle(
            speed_major=4.0,
            speed_minor=3.2,
            cap=3.0,
            explore=(0.03, 0.01),
            lateral=0.2,
            stop_prob=0.65,
            dwell=(5.0, 30.0),
            jam_prob=0.3,
        ),
    ),
}

LOCATIONS: tuple[str, ...] = tuple(sorted(LAYOUTS))
