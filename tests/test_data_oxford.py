"""Oxford "benchmark_datasets" adapter and the
PointNetVLAD evaluation protocol, on a tiny fixture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import (
    OXFORD_EAST0,
    OXFORD_NORTH0,
    OXFORD_PLACES,
    OXFORD_RUNS,
    oxford_place_points,
    write_benchmark,
)
from placecell.baselines import ScanContext, ScanContextDatabase
from placecell.data import oxford
from placecell.data.base import ScanRecord
from placecell.errors import DataError, ScanError
from placecell.evaluation import oxford_protocol
from placecell.evaluation.metrics import k_one_percent_database


@pytest.fixture(scope="module")
def bench_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_benchmark(tmp_path_factory.mktemp("oxford"))


def test_read_lists_every_submap_as_a_record(bench_root: Path) -> None:
    assert oxford.detect(bench_root) and oxford.detect(bench_root / "oxford")
    assert not oxford.detect(bench_root.parent / "nothing-here")
    ds = oxford.read(bench_root)
    assert ds.kind == "oxford" and ds.name == "oxford" and len(ds.problems) == 0
    assert len(ds.records) == len(OXFORD_RUNS) * OXFORD_PLACES
    rec = ds.records[OXFORD_PLACES + 3]  # run 1, place 3
    assert rec.token == f"{OXFORD_RUNS[1]}/{1400000000000000 + 10**10 + 3 * 2_000_000}"
    assert (rec.map_name, rec.scene, rec.log, rec.split, rec.fmt) == (
        "oxford",
        OXFORD_RUNS[1],
        OXFORD_RUNS[1],
        "all",
        "oxford",
    )
    assert (rec.x, rec.y, rec.yaw) == (OXFORD_NORTH0 + 30.5, OXFORD_EAST0 + 1.5, 0.0)
    assert rec.timestamp == int(rec.token.split("/")[1])
    assert (
        rec.path
        == bench_root / "oxford" / OXFORD_RUNS[1] / "pointcloud_20m" / f"{rec.timestamp}.bin"
    )
    assert ds.maps() == ["oxford"]


def test_load_returns_five_columns_with_unknown_intensity_and_ring(bench_root: Path) -> None:
    rec = oxford.read(bench_root).records[5]
    pts = oxford.load(rec.path)
    assert pts.shape == (4096, 5) and pts.dtype == np.float32
    np.testing.assert_allclose(pts[:, :3], oxford_place_points(5, 0).astype(np.float32))
    assert (pts[:, 3] == 0).all() and (pts[:, 4] == -1).all()


def test_bad_submaps_are_counted_and_refused_by_name(tmp_path: Path) -> None:
    root = write_benchmark(tmp_path, runs=OXFORD_RUNS[:2], n=4)
    files = sorted((root / "oxford" / OXFORD_RUNS[0] / "pointcloud_20m").iterdir())
    files[0].write_bytes(files[0].read_bytes()[:-5])  # truncated mid-float
    files[1].write_bytes(b"")
    files[2].unlink()
    ds = oxford.read(root)
    assert len(ds.records) == 8 and len(ds.problems) == 3
    assert ds.problems.counts() == {"truncated": 1, "empty file": 1, "missing file": 1}
    assert len(ds.good_records()) == 5
    with pytest.raises(ScanError, match=r"not a multiple of 24 \(float64 × 3") as exc:
        oxford.load(files[0])
    assert str(files[0]) in str(exc.value) and "restore" in str(exc.value)
    with pytest.raises(ScanError, match="missing file"):
        oxford.load(files[2])
    nan = np.zeros((100, 3))
    nan[7, 1] = np.nan
    nan.tofile(files[3])
    with pytest.raises(ScanError, match="non-finite"):
        oxford.load(files[3])


@pytest.mark.parametrize(
    "text, match",
    [
        ("timestamp,northing\n1,2\n", r"missing column\(s\) \['easting'\]"),
        (
            "timestamp,northing,easting\n1,2,abc\n",
            "line 2: .* not an integer timestamp and two numbers",
        ),
        ("timestamp,northing,easting\n1,2,3\n1,4,5\n", "line 3: timestamp 1 is listed twice"),
        ("timestamp,northing,easting\n1,2\n", "line 2: 2 fields"),
        ("", "empty CSV"),
    ],
)
def test_malformed_csv_is_a_data_error_naming_the_file(
    tmp_path: Path, text: str, match: str
) -> None:
    root = write_benchmark(tmp_path, runs=OXFORD_RUNS[:1], n=2)
    csv_path = root / "oxford" / OXFORD_RUNS[0] / oxford.LOCATIONS_CSV
    csv_path.write_text(text)
    with pytest.raises(DataError, match=match) as exc:
        oxford.read(root)
    assert (
        str(exc.value).startswith(str(csv_path)) and exc.value.hint
    )  # names the file, says what to do


def test_run_without_locations_csv_and_empty_root_are_errors(tmp_path: Path) -> None:
    root = write_benchmark(tmp_path, runs=OXFORD_RUNS[:2], n=2)
    (root / "oxford" / OXFORD_RUNS[1] / oxford.LOCATIONS_CSV).unlink()
    with pytest.raises(DataError, match=f"{OXFORD_RUNS[1]}.*missing file"):
        oxford.read(root)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no run folder"):
        oxford.read(tmp_path / "empty")


def test_protocol_pairs_queries_in_test_regions_and_positives(bench_root: Path) -> None:
    records = oxford.read(bench_root).records
    pairs = oxford_protocol.oxford_protocol(records)
    assert [(p.database_run, p.query_run) for p in pairs] == [
        (a, b) for a in OXFORD_RUNS for b in OXFORD_RUNS if a != b
    ]
    north = np.array([r.x for r in records])
    for p in pairs:
        assert len(p.database) == OXFORD_PLACES and p.k_one_percent == 1  # round(30 / 100) → min 1
        assert all(records[i].scene == p.query_run for i in p.queries)
        # queries: strictly within 150 m of the region
        # centre (here: northing offsets −150 < d < 150)
        d = north[p.queries] - oxford_protocol.TEST_REGIONS[0][0]
        assert (np.abs(d) < 150).all() and len(p.queries) == OXFORD_PLACES - 6
        assert p.has_positive.all()
    everyone = oxford_protocol.oxford_protocol(records, regions=None)
    assert all(len(p.queries) == OXFORD_PLACES for p in everyone)
    with pytest.raises(ValueError, match="regions=None"):
        oxford_protocol.oxford_protocol(records, regions=[(0.0, 0.0)])
    with pytest.raises(ValueError, match="at least two runs"):
        oxford_protocol.oxford_protocol(records, runs=[OXFORD_RUNS[0]])


def test_evaluation_runs_and_one_percent_k(tmp_path: Path) -> None:
    names = [f"2015-{i:02d}" for i in range(45)]
    for name in names[::-1]:
        (tmp_path / "oxford" / name).mkdir(parents=True)
    chosen = oxford_protocol.evaluation_runs(tmp_path)
    assert (
        len(chosen) == 23
        and chosen[0] == "2015-05"
        and chosen[-1] == "2015-44"
        and "2015-08" not in chosen
    )
    (tmp_path / "oxford" / names[0]).rmdir()
    with pytest.raises(DataError, match="44 entries"):
        oxford_protocol.evaluation_runs(tmp_path / "oxford")
    assert [k_one_percent_database(n) for n in (30, 149, 150, 250, 350)] == [1, 1, 2, 2, 4]


def _line_records(run: str, north: list[float]) -> list[ScanRecord]:
    return [
        ScanRecord(
            f"{run}/{i}",
            "oxford",
            run,
            i,
            n,
            0.0,
            0.0,
            Path(f"{run}/{i}.bin"),
            split="all",
            fmt="oxford",
        )
        for i, n in enumerate(north)
    ]


def test_recall_math_by_hand() -> None:
    db = _line_records("a", [100.0 * i for i in range(250)])  # 250 scans → 1 % K = round(2.5) = 2
    qs = _line_records(
        "b", [1.0, 101.0, 201.0, 90000.0]
    )  # the last has no database scan within 25 m
    pairs = oxford_protocol.oxford_protocol(db + qs, regions=None)
    ab = next(p for p in pairs if p.database_run == "a")
    assert ab.k_one_percent == 2 and ab.has_positive.tolist() == [True, True, True, False]
    far = [100, 101, 102]
    ranked = np.array([[0, *far], [far[0], 1, *far[1:]], [*far[:2], 2, far[2]], far + [103]])
    res = oxford_protocol.pair_recall(ab, ranked)
    assert res["evaluated"] == 3
    np.testing.assert_allclose(res["recall@N"], [100 / 3, 200 / 3, 100.0, 100.0])
    assert res["recall@1%"] == pytest.approx(200 / 3)
    ba = next(
        p for p in pairs if p.database_run == "b"
    )  # 4 db scans; only scans 0, 1, 2 of "a" have a positive
    ranked_ba = np.tile(np.array([3, 0, 1, 2]), (250, 1))
    ranked_ba[:3, 0] = [0, 1, 2]  # queries 0, 1, 2 are found at rank 1; the rest have no positive
    total = oxford_protocol.oxford_recall([ab, ba], [ranked, ranked_ba])
    assert total["pairs"] == 2 and total["queries_evaluated"] == 6
    assert total["AR@1"] == pytest.approx((100 / 3 + 100) / 2)
    assert total["AR@1%"] == pytest.approx((200 / 3 + 100) / 2)
    with pytest.raises(ValueError, match="Recall@1% needs 2"):
        oxford_protocol.pair_recall(ab, ranked[:, :1])


def test_oracle_and_learned_style_rankings(bench_root: Path) -> None:
    records = oxford.read(bench_root).records
    pairs = oxford_protocol.oxford_protocol(records)
    xy = np.array([(r.x, r.y) for r in records])
    res = oxford_protocol.oxford_recall(
        pairs, oxford_protocol.rank_by_embedding(pairs, xy)
    )  # position as the embedding: an oracle
    assert res["AR@1"] == pytest.approx(100.0) and res["AR@1%"] == pytest.approx(100.0)
    assert res["pairs"] == 6 and len(res["recall@N"]) == oxford_protocol.RECALL_N
    noise = np.random.default_rng(0).normal(size=(len(records), 8))
    chance = oxford_protocol.oxford_recall(pairs, oxford_protocol.rank_by_embedding(pairs, noise))
    assert chance["AR@1"] < 50.0  # a random embedding rarely finds one of ~5 positives among 30


def test_scan_context_end_to_end_on_the_fixture(bench_root: Path) -> None:
    ds = oxford.read(bench_root)
    pairs = oxford_protocol.oxford_protocol(ds.records)
    sc = ScanContext(max_range=1.5, lidar_height=1.0)  # submaps are normalised to [-1, 1]
    descs = sc.describe_many((oxford.load(r.path) for r in ds.records), total=len(ds.records))
    rankings = []
    for p in pairs:
        db = ScanContextDatabase(descs[p.database], sc)
        rankings.append(db.search_many(descs[p.queries], k=oxford_protocol.RECALL_N).rows)
    res = oxford_protocol.oxford_recall(pairs, rankings)
    assert res["AR@1"] == pytest.approx(100.0)  # same places, small noise: always found
