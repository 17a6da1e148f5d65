"""Oxford "benchmark_datasets" adapter and the PointNetVLAD evaluation protocol, on a tiny fixture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from placecell.baselines import ScanContext, ScanContextDatabase
from placecell.data import oxford
from placecell.data.record import DataError, ScanError, ScanRecord
from placecell.metrics import k_one_percent_database

RUNS = ("2014-05-19-13-20-57", "2014-06-24-14-47-45", "2014-11-14-16-34-33")
N_PLACES = 30  # submaps 10 m apart along northing, from 203 m south of test region 1's centre
NORTH0, EAST0 = oxford.TEST_REGIONS[0][0] - 203.0, oxford.TEST_REGIONS[0][1]


def place_points(place: int, run: int) -> np.ndarray:
    """4096 normalised points: the place's own structure (seeded by place) plus per-run noise."""
    base = np.random.default_rng(place).uniform(-1, 1, (4096, 3))
    base[:, 2] = np.abs(base[:, 2]) * np.random.default_rng(place + 100).uniform(0.1, 1.0, 4096) - 0.5
    noisy = base + np.random.default_rng(1000 * run + place).normal(0, 0.003, base.shape)
    return np.clip(noisy, -1, 1)[np.random.default_rng(run).permutation(4096)]


def write_benchmark(root: Path, runs: tuple[str, ...] = RUNS, n: int = N_PLACES) -> Path:
    """benchmark_datasets/oxford/<run>/{pointcloud_20m/<ts>.bin, pointcloud_locations_20m.csv}."""
    for r, run in enumerate(runs):
        d = root / "benchmark_datasets" / "oxford" / run
        (d / oxford.POINTS_DIR).mkdir(parents=True)
        lines = ["timestamp,northing,easting"]
        for i in range(n):
            ts = 1400000000000000 + r * 10**10 + i * 2_000_000
            north, east = NORTH0 + 10.0 * i + 0.5 * r, EAST0 + 1.5 * r
            place_points(i, r).astype("<f8").tofile(d / oxford.POINTS_DIR / f"{ts}.bin")
            lines.append(f"{ts},{north!r},{east!r}")
        (d / oxford.LOCATIONS_CSV).write_text("\n".join(lines) + "\n")
    return root / "benchmark_datasets"


@pytest.fixture(scope="module")
def bench_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_benchmark(tmp_path_factory.mktemp("oxford"))


def test_read_lists_every_submap_as_a_record(bench_root: Path) -> None:
    assert oxford.detect(bench_root) and oxford.detect(bench_root / "oxford")
    assert not oxford.detect(bench_root.parent / "nothing-here")
    ds = oxford.read(bench_root)
    assert ds.kind == "oxford" and ds.name == "oxford" and len(ds.problems) == 0
    assert len(ds.records) == len(RUNS) * N_PLACES
    rec = ds.records[N_PLACES + 3]  # run 1, place 3
    assert rec.token == f"{RUNS[1]}/{1400000000000000 + 10**10 + 3 * 2_000_000}"
    assert (rec.map_name, rec.scene, rec.log, rec.split, rec.fmt) == ("oxford", RUNS[1], RUNS[1], "all", "oxford")
    assert (rec.x, rec.y, rec.yaw) == (NORTH0 + 30.5, EAST0 + 1.5, 0.0)
    assert rec.timestamp == int(rec.token.split("/")[1])
    assert rec.path == bench_root / "oxford" / RUNS[1] / "pointcloud_20m" / f"{rec.timestamp}.bin"
    assert ds.maps() == ["oxford"]


def test_load_returns_five_columns_with_unknown_intensity_and_ring(bench_root: Path) -> None:
    rec = oxford.read(bench_root).records[5]
    pts = oxford.load(rec.path)
    assert pts.shape == (4096, 5) and pts.dtype == np.float32
    np.testing.assert_allclose(pts[:, :3], place_points(5, 0).astype(np.float32))
    assert (pts[:, 3] == 0).all() and (pts[:, 4] == -1).all()


def test_bad_submaps_are_counted_and_refused_by_name(tmp_path: Path) -> None:
    root = write_benchmark(tmp_path, runs=RUNS[:2], n=4)
    files = sorted((root / "oxford" / RUNS[0] / "pointcloud_20m").iterdir())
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


@pytest.mark.parametrize("text, match", [
    ("timestamp,northing\n1,2\n", r"missing column\(s\) \['easting'\]"),
    ("timestamp,northing,easting\n1,2,abc\n", "line 2: .* not an integer timestamp and two numbers"),
    ("timestamp,northing,easting\n1,2,3\n1,4,5\n", "line 3: timestamp 1 is listed twice"),
    ("timestamp,northing,easting\n1,2\n", "line 2: 2 fields"),
    ("", "empty CSV"),
])
def test_malformed_csv_is_a_data_error_naming_the_file(tmp_path: Path, text: str, match: str) -> None:
    root = write_benchmark(tmp_path, runs=RUNS[:1], n=2)
    csv_path = root / "oxford" / RUNS[0] / oxford.LOCATIONS_CSV
    csv_path.write_text(text)
    with pytest.raises(DataError, match=match) as exc:
        oxford.read(root)
    assert str(exc.value).startswith(str(csv_path)) and exc.value.hint  # names the file, says what to do


def test_run_without_locations_csv_and_empty_root_are_errors(tmp_path: Path) -> None:
    root = write_benchmark(tmp_path, runs=RUNS[:2], n=2)
    (root / "oxford" / RUNS[1] / oxford.LOCATIONS_CSV).unlink()
    with pytest.raises(DataError, match=f"{RUNS[1]}.*missing file"):
        oxford.read(root)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DataError, match="no run folder"):
        oxford.read(tmp_path / "empty")


def test_protocol_pairs_queries_in_test_regions_and_positives(bench_root: Path) -> None:
    records = oxford.read(bench_root).records
    pairs = oxford.oxford_protocol(records)
    assert [(p.database_run, p.query_run) for p in pairs] == [(a, b) for a in RUNS for b in RUNS if a != b]
    north = np.array([r.x for r in records])
    for p in pairs:
        assert len(p.database) == N_PLACES and p.k_one_percent == 1  # round(30 / 100) → min 1
        assert all(records[i].scene == p.query_run for i in p.queries)
        # queries: strictly within 150 m of the region centre (here: northing offsets −150 < d < 150)
        d = north[p.queries] - oxford.TEST_REGIONS[0][0]
        assert (np.abs(d) < 150).all() and len(p.queries) == N_PLACES - 6
        assert p.has_positive.all()
    everyone = oxford.oxford_protocol(records, regions=None)
    assert all(len(p.queries) == N_PLACES for p in everyone)
    with pytest.raises(ValueError, match="regions=None"):
        oxford.oxford_protocol(records, regions=[(0.0, 0.0)])
    with pytest.raises(ValueError, match="at least two runs"):
        oxford.oxford_protocol(records, runs=[RUNS[0]])


def test_evaluation_runs_and_one_percent_k(tmp_path: Path) -> None:
    names = [f"2015-{i:02d}" for i in range(45)]
    for name in names[::-1]:
        (tmp_path / "oxford" / name).mkdir(parents=True)
    chosen = oxford.evaluation_runs(tmp_path)
    assert len(chosen) == 23 and chosen[0] == "2015-05" and chosen[-1] == "2015-44" and "2015-08" not in chosen
    (tmp_path / "oxford" / names[0]).rmdir()
    with pytest.raises(DataError, match="44 entries"):
        oxford.evaluation_runs(tmp_path / "oxford")
    assert [k_one_percent_database(n) for n in (30, 149, 150, 250, 350)] == [1, 1, 2, 2, 4]


def _line_records(run: str, north: list[float]) -> list[ScanRecord]:
    return [ScanRecord(f"{run}/{i}", "oxford", run, i, n, 0.0, 0.0, Path(f"{run}/{i}.bin"), split="all", fmt="oxford")
            for i, n in enumerate(north)]


def test_recall_math_by_hand() -> None:
    db = _line_records("a", [100.0 * i for i in range(250)])  # 250 scans → 1 % K = round(2.5) = 2
    qs = _line_records("b", [1.0, 101.0, 201.0, 90000.0])  # the last has no database scan within 25 m
    pairs = oxford.oxford_protocol(db + qs, regions=None)
    ab = next(p for p in pairs if p.database_run == "a")
    assert ab.k_one_percent == 2 and ab.has_positive.tolist() == [True, True, True, False]
    far = [100, 101, 102]
    ranked = np.array([[0, *far], [far[0], 1, *far[1:]], [*far[:2], 2, far[2]], far + [103]])
    res = oxford.pair_recall(ab, ranked)
    assert res["evaluated"] == 3
    np.testing.assert_allclose(res["recall@N"], [100 / 3, 200 / 3, 100.0, 100.0])
    assert res["recall@1%"] == pytest.approx(200 / 3)
    ba = next(p for p in pairs if p.database_run == "b")  # 4 db scans; only scans 0, 1, 2 of "a" have a positive
    ranked_ba = np.tile(np.array([3, 0, 1, 2]), (250, 1))
    ranked_ba[:3, 0] = [0, 1, 2]  # queries 0, 1, 2 are found at rank 1; the rest have no positive
    total = oxford.oxford_recall([ab, ba], [ranked, ranked_ba])
    assert total["pairs"] == 2 and total["queries_evaluated"] == 6
    assert total["AR@1"] == pytest.approx((100 / 3 + 100) / 2)
    assert total["AR@1%"] == pytest.approx((200 / 3 + 100) / 2)
    with pytest.raises(ValueError, match="Recall@1% needs 2"):
        oxford.pair_recall(ab, ranked[:, :1])


def test_oracle_and_learned_style_rankings(bench_root: Path) -> None:
    records = oxford.read(bench_root).records
    pairs = oxford.oxford_protocol(records)
    xy = np.array([(r.x, r.y) for r in records])
    res = oxford.oxford_recall(pairs, oxford.rank_by_embedding(pairs, xy))  # position as the embedding: an oracle
    assert res["AR@1"] == pytest.approx(100.0) and res["AR@1%"] == pytest.approx(100.0)
    assert res["pairs"] == 6 and len(res["recall@N"]) == oxford.RECALL_N
    noise = np.random.default_rng(0).normal(size=(len(records), 8))
    chance = oxford.oxford_recall(pairs, oxford.rank_by_embedding(pairs, noise))
    assert chance["AR@1"] < 50.0  # a random embedding rarely finds one of ~5 positives among 30


def test_scan_context_end_to_end_on_the_fixture(bench_root: Path) -> None:
    ds = oxford.read(bench_root)
    pairs = oxford.oxford_protocol(ds.records)
    sc = ScanContext(max_range=1.5, lidar_height=1.0)  # submaps are normalised to [-1, 1]
    descs = sc.describe_many((oxford.load(r.path) for r in ds.records), total=len(ds.records))
    rankings = []
    for p in pairs:
        db = ScanContextDatabase(descs[p.database], sc)
        rankings.append(db.search_many(descs[p.queries], k=oxford.RECALL_N).rows)
    res = oxford.oxford_recall(pairs, rankings)
    assert res["AR@1"] == pytest.approx(100.0)  # same places, small noise: always found
