"""Sizes of the simulated worlds: ``tiny`` (tests), ``small`` (the demo), ``bench`` (the
benchmark world) and ``full`` (nuScenes-like counts).

A profile fixes, per map, the extent, the number of logs (dates) and how many go to
``v1.0-test``, and the scenes per log; the location's character (streets, buildings, driving)
lives in :mod:`placecell.sim.layouts`. ``full`` follows nuScenes: about 34k trainval and 6k test
keyframes, Boston about 55 %, One North 21 %, Queenstown 13.5 %, Holland Village 10 % (no test
logs), 20 s scenes with about 40 keyframes.

>>> p = get_profile("tiny")
>>> sorted(p.maps)[0], p.maps["singapore-hollandvillage"].test_logs
('boston-seaport', 0)
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

__all__ = ["MapProfile", "Profile", "PROFILES", "get_profile"]


class MapProfile(BaseModel):
    """Counts for one map: ``logs`` dates in all (``test_logs`` of them in v1.0-test)."""

    model_config = ConfigDict(frozen=True)

    extent: tuple[float, float] = Field(description="map width and height in metres")
    logs: int = Field(ge=1)
    test_logs: int = Field(ge=0)
    scenes_per_log: tuple[int, int] = (8, 12)
    keyframes_per_scene: tuple[int, ...] = (39, 40, 40, 41)


class Profile(BaseModel):
    """A whole world: the four maps and the sensor resolution."""

    model_config = ConfigDict(frozen=True)

    name: str
    description: str
    n_azimuth: int = 1080
    maps: dict[str, MapProfile]

    def expected_keyframes(self) -> int:
        """Mean keyframe count (the drawn scenes per log vary around it)."""
        total = 0.0
        for m in self.maps.values():
            kf = sum(m.keyframes_per_scene) / len(m.keyframes_per_scene)
            total += m.logs * 0.5 * (m.scenes_per_log[0] + m.scenes_per_log[1]) * kf
        return int(round(total))


def _maps(
    ext: dict[str, tuple[float, float]],
    logs: dict[str, tuple[int, int, int, int]],
    keys: tuple[int, ...] = (39, 40, 40, 41),
) -> dict[str, MapProfile]:
    """``logs[map]`` = (logs, test logs, fewest and most scenes per log)."""
    return {
        m: MapProfile(
            extent=ext[m],
            logs=logs[m][0],
            test_logs=logs[m][1],
            scenes_per_log=logs[m][2:],
            keyframes_per_scene=keys,
        )
        for m in ext
    }


BOS, ONE, QUE, HOL = (
    "boston-seaport",
    "singapore-onenorth",
    "singapore-queenstown",
    "singapore-hollandvillage",
)

PROFILES: dict[str, Profile] = {
    "tiny": Profile(
        name="tiny",
        description="seconds: a few short scenes per map, quarter azimuth resolution",
        n_azimuth=216,
        maps=_maps(
            {BOS: (420.0, 340.0), ONE: (620.0, 520.0), QUE: (440.0, 380.0), HOL: (300.0, 260.0)},
            {BOS: (3, 1, 2, 2), ONE: (3, 1, 2, 2), QUE: (3, 1, 2, 2), HOL: (2, 0, 2, 2)},
            (8,),
        ),
    ),
    "small": Profile(
        name="small",
        description="the demo: about 2,000 keyframes over the four maps",
        maps=_maps(
            {BOS: (600.0, 460.0), ONE: (640.0, 540.0), QUE: (520.0, 440.0), HOL: (380.0, 320.0)},
            {BOS: (16, 2, 1, 2), ONE: (9, 1, 1, 2), QUE: (9, 2, 1, 2), HOL: (7, 0, 1, 2)},
        ),
    ),
    "bench": Profile(
        name="bench",
        description="the benchmark world: about 15,000 keyframes",
        maps=_maps(
            {BOS: (1200.0, 900.0), ONE: (1100.0, 950.0), QUE: (900.0, 800.0), HOL: (550.0, 480.0)},
            {BOS: (36, 6, 4, 8), ONE: (22, 3, 3, 5), QUE: (20, 6, 3, 5), HOL: (16, 0, 2, 5)},
        ),
    ),
    "full": Profile(
        name="full",
        description="nuScenes-like: about 34k trainval and 6k test keyframes",
        maps=_maps(
            {
                BOS: (1800.0, 1300.0),
                ONE: (1500.0, 1300.0),
                QUE: (1300.0, 1100.0),
                HOL: (800.0, 650.0),
            },
            {BOS: (80, 12, 5, 9), ONE: (40, 4, 4, 8), QUE: (32, 10, 3, 7), HOL: (24, 0, 3, 6)},
        ),
    ),
}


def get_profile(name: str) -> Profile:
    """The named profile; a clear error lists the known names."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(
            f"unknown simulator profile {name!r}; choose one of {', '.join(PROFILES)}"
        ) from None
