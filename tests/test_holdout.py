"""Hold one map out and ensembles: a held-out run never trains on its map, the ensemble aggregations
are what they claim, and ``placecell bench holdout`` runs end to end on the tiny world — every
number equal to recompute_from_csv, md/json/png written, a second run skipping everything."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import tiny_overrides
from placecell.cli import app
from placecell.config.presets import preset_dir
from placecell.data import open_dataset
from placecell.errors import ConfigError, DataError
from placecell.evaluation.ensemble import (
    EnsembleRetriever,
    Member,
    aggregate,
    ensemble_split,
    l2_normalise,
)
from placecell.evaluation.evaluate import evaluate_with, recompute_from_csv
from placecell.evaluation.retrievals_csv import read_csv
from placecell.models.trained import load_checkpoint
from placecell.places.labels import ClassSpace
from placecell.places.protocols import make_split
from placecell.studies.holdout import run_holdout, study_configs
from placecell.studies.holdout_report import ALL_MAPS, holdout_name, ood_table, paper_table

HOLLAND, BOSTON = (
    "singapore-hollandvillage",
    "boston-seaport",
)  # tiny: Holland has matched val queries, Boston none
MAPS = [HOLLAND, BOSTON]
LITE = preset_dir() / "lite.yaml"  # the command's default config
OVERRIDES = tiny_overrides("train.epochs=1", "train.max_steps=2", "train.val_every=0")


def read(path: Path | str) -> dict:
    return json.loads(Path(path).read_text())


@pytest.fixture(scope="module")
def study(tiny_world: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("holdout") / "study"
    res = CliRunner().invoke(
        app,
        [
            "bench",
            "holdout",
            "--config",
            str(LITE),
            "--dataroot",
            str(tiny_world),
            "--maps",
            ",".join(MAPS),
            "--out",
            str(out),
            *OVERRIDES,
        ],
    )
    assert res.exit_code == 0, res.output
    return out, read(out / "holdout.json")


def last(out: Path, result: dict, name: str) -> Path:
    return Path(result["runs"][name]["run"]) / "checkpoints" / "last.pt"


# aggregation --------------------------------------------------------------------------------------
def test_mean_is_the_renormalised_mean_of_normalised_embeddings() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(5, 8)) * 3, rng.normal(size=(5, 8)) * 0.1
    got = aggregate([a, b], "mean")
    want = l2_normalise(a) + l2_normalise(b)
    np.testing.assert_allclose(
        got, want / np.linalg.norm(want, axis=1, keepdims=True), rtol=1e-5, atol=1e-6
    )
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, rtol=1e-5)
    assert got.dtype == np.float32


def test_concat_has_unit_norm_and_scores_the_mean_cosine() -> None:
    rng = np.random.default_rng(1)
    a, b, c = rng.normal(size=(4, 8)), rng.normal(size=(4, 3)) * 7, rng.normal(size=(4, 5))
    got = aggregate([a, b, c], "concat")
    assert got.shape == (4, 16)
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, rtol=1e-5)
    q = [rng.normal(size=(1, 8)), rng.normal(size=(1, 3)), rng.normal(size=(1, 5))]
    cosines = [l2_normalise(x) @ l2_normalise(y).T for x, y in zip(q, (a, b, c))]
    np.testing.assert_allclose(
        aggregate(q, "concat") @ got.T, np.mean(cosines, axis=0), rtol=1e-5, atol=1e-6
    )


def test_one_member_is_the_normalised_single_embedding_and_bad_input_is_refused() -> None:
    x = np.random.default_rng(2).normal(size=(6, 4))
    for how in ("mean", "concat"):
        np.testing.assert_allclose(aggregate([x], how), l2_normalise(x), rtol=1e-6)
    with pytest.raises(ValueError, match="one embedding size"):
        aggregate([x, x[:, :3]], "mean")
    with pytest.raises(ValueError, match="different numbers of scans"):
        aggregate([x, x[:5]], "concat")
    with pytest.raises(ValueError, match="unknown aggregation 'max'"):
        aggregate([x], "max")


# the held-out runs --------------------------------------------------------------------------------
def test_a_held_out_run_never_trains_on_its_map(study: tuple[Path, dict], tiny_world: Path) -> None:
    out, result = study
    records = open_dataset(tiny_world).records
    for m in MAPS:
        _, ckpt = load_checkpoint(last(out, result, holdout_name(m)))
        classes = ClassSpace.from_dict(ckpt["classes"])
        assert (
            ckpt["config"]["data"]["protocol"] == "holdout"
            and ckpt["config"]["data"]["holdout_map"] == m
        )
        assert classes.map_names.index(m) not in set(
            classes.cells[:, 2].tolist()
        )  # no class on the held-out map
        others = make_split([r for r in records if r.map_name != m], "paper")
        assert classes == ClassSpace.from_records(
            others.train_records(), 1.0, classes.map_names
        )  # the others' cells
        run = read(Path(result["runs"][holdout_name(m)]["run"]) / "metrics.json")
        assert run["train_scans"] == len(others.train_records())
        ev = read(Path(result["runs"][holdout_name(m)]["run"]) / "eval-last" / "metrics.json")
        assert (
            ev["protocol"] == "holdout"
            and ev["holdout_map"] == m
            and list(ev["index"]["counts"]) == [m]
        )
    all_classes = ClassSpace.from_dict(load_checkpoint(last(out, result, ALL_MAPS))[1]["classes"])
    assert {all_classes.map_names.index(m) for m in MAPS} <= set(all_classes.cells[:, 2].tolist())


def test_paper_and_holdout_splits_score_the_same_scans_of_a_map(study: tuple[Path, dict]) -> None:
    _, result = study
    ev = result["evaluations"]
    for m in MAPS:
        sets = []
        for key in (
            f"{ALL_MAPS} on paper",
            f"{ALL_MAPS} on {holdout_name(m)}",
            f"{holdout_name(m)} on {holdout_name(m)}",
        ):
            ret, _ = read_csv((Path(ev[key]["file"]).parent / "retrievals.csv").read_text())
            sel = [i for i, name in enumerate(ret.map_name) if name == m]
            sets.append(
                sorted(
                    (ret.query_token[i], ret.query_set[i], bool(ret.matched[i]), ret.db_size[i])
                    for i in sel
                )
            )
        assert sets[0] == sets[1] == sets[2] and sets[0]


# the study ----------------------------------------------------------------------------------------
def test_every_number_is_recomputed_from_the_retrievals(study: tuple[Path, dict]) -> None:
    out, result = study
    assert result == read(out / "holdout.json") and result["maps"] == MAPS
    recomputed = {}
    for key, e in result["evaluations"].items():
        folder = Path(e["file"]).parent
        recomputed[key] = recompute_from_csv(folder / "retrievals.csv")
        assert recomputed[key] == read(e["file"])["metrics"]
        assert {"metrics.md", "retrievals.csv"} <= {p.name for p in folder.iterdir()}
        assert (folder / "plots" / "recall_vs_k_val.png").is_file()
    assert len(result["evaluations"]) == 3 + 2 * len(MAPS) + 2 * (1 + len(MAPS))

    def value(key: str, m: str, rk: str, metric: str) -> float | None:
        radii = recomputed[key]["sets"]["val"]["maps"][m]["radii"][rk]
        return radii["recall@1" if metric == "recall@1" else "recall@1%cls"]

    split_of = {
        "in-domain": (ALL_MAPS, "paper"),
        "all-maps, holdout split": (ALL_MAPS, "M"),
        "out-of-domain": ("held", "M"),
        "ensemble mean": ("ensemble-mean", "M"),
        "ensemble concat": ("ensemble-concat", "M"),
    }
    checked = 0
    for m in MAPS:
        h = holdout_name(m)
        for col, (model, split) in split_of.items():
            key = f"{h if model == 'held' else model} on {h if split == 'M' else split}"
            for rk in ("2", "9", "18"):
                for metric in ("recall@1", "recall@1%"):
                    assert result["ood"][m][col][rk][metric] == value(key, m, rk, metric)
                    checked += result["ood"][m][col][rk][metric] is not None
        for model in result["paper_models"]:
            assert result["paper"][m][model]["18"]["recall@1"] == value(
                f"{model} on paper", m, "18", "recall@1"
            )
    assert checked > 0  # Holland Village has matched val queries on the tiny world
    assert (
        result["ood"]["mean"]["out-of-domain"]["18"]["recall@1"]
        == result["ood"][HOLLAND]["out-of-domain"]["18"]["recall@1"]
    )
    columns, rows = ood_table(result)
    assert columns[3:] == [
        "in-domain",
        "all-maps, holdout split",
        "out-of-domain",
        "ensemble mean",
        "ensemble concat",
    ]
    assert len(rows) == 6 * (len(MAPS) + 2) and rows[0][:3] == [
        HOLLAND,
        result["ood"][HOLLAND]["out-of-domain"]["n_queries"],
        "R@1 2 m",
    ]
    assert rows[4][3:] == [result["ood"][HOLLAND][c]["18"]["recall@1"] for c in columns[3:]]
    pcols, prows = paper_table(result)
    assert pcols[3:] == [ALL_MAPS, *map(holdout_name, MAPS), "ensemble-mean", "ensemble-concat"]
    assert prows[-12][0] == "mean (MAR)" and prows[-6][0] == "all queries"
    # all queries: each map's Recall weighted by its matched queries, i.e. every query once
    parts = [result["ood"][m]["out-of-domain"] for m in MAPS]
    n = [p["n_queries"] for p in parts]
    assert result["ood"]["all"]["out-of-domain"]["n_queries"] == sum(n)
    assert result["ood"]["all"]["out-of-domain"]["18"]["recall@1"] == pytest.approx(
        sum(k * p["18"]["recall@1"] for k, p in zip(n, parts) if k) / sum(n)
    )


def test_files_and_ensemble_description(study: tuple[Path, dict]) -> None:
    out, result = study
    md = (out / "holdout.md").read_text()
    assert "## Out-of-domain: each held-out map" in md and "never saw" in md and " † |" in md
    assert (
        "| held-out map | queries | metric | in-domain | all-maps, holdout split | out-of-domain |"
        in md
    )
    assert (out / "holdout.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    ens = read(result["evaluations"][f"ensemble-concat on {holdout_name(HOLLAND)}"]["file"])
    assert ens["ensemble"]["aggregation"] == "concat" and ens["ensemble"]["size"] == len(MAPS)
    assert ens["index"]["metric"] == "ip" and ens["holdout_map"] == HOLLAND
    assert ens["checkpoints"] == [str(last(out, result, holdout_name(m))) for m in MAPS]


def test_a_second_run_skips_everything(study: tuple[Path, dict], tiny_world: Path) -> None:
    out, result = study
    stamps = {k: Path(e["file"]).stat().st_mtime_ns for k, e in result["evaluations"].items()}
    again = run_holdout(LITE, tiny_world, out, maps=MAPS, overrides=OVERRIDES)
    assert {r["action"] for r in again["runs"].values()} == {"skipped"}
    assert {e["action"] for e in again["evaluations"].values()} == {"skipped"}
    assert stamps == {
        k: Path(e["file"]).stat().st_mtime_ns for k, e in again["evaluations"].items()
    }
    assert again["ood"] == result["ood"] and again["paper"] == result["paper"]


def test_study_refuses_keys_it_sets_and_unknown_maps(tiny_world: Path) -> None:
    names = [BOSTON, HOLLAND]
    with pytest.raises(
        ConfigError, match="override 'data.protocol=lcpr': the holdout study sets this key itself"
    ):
        study_configs(None, tiny_world, names, overrides=["data.protocol=lcpr"])
    with pytest.raises(DataError, match="--maps names \\['atlantis'\\]"):
        study_configs(None, tiny_world, names, maps=["atlantis"])
    with pytest.raises(DataError, match="at least two maps"):
        study_configs(None, tiny_world, [BOSTON])
    chosen, cfgs = study_configs(None, tiny_world, names, maps=[HOLLAND])
    assert chosen == [HOLLAND] and list(cfgs) == [ALL_MAPS, holdout_name(HOLLAND)]
    assert (
        cfgs[ALL_MAPS].data.protocol == "paper"
        and cfgs[holdout_name(HOLLAND)].data.holdout_map == HOLLAND
    )


# ensembles through evaluate_with and the CLI ------------------------------------------------------
def test_one_member_ensemble_equals_the_single_model(
    study: tuple[Path, dict], tiny_world: Path, tmp_path: Path
) -> None:
    out, result = study
    member = Member.load(last(out, result, holdout_name(HOLLAND)))
    dataset = open_dataset(tiny_world)
    records = dataset.records[:12]
    single, _ = member.retriever.encode(dataset, records, "single")
    for how in ("mean", "concat"):
        emb, problems = EnsembleRetriever([member], how).encode(dataset, records, "ensemble")
        assert len(problems) == 0
        np.testing.assert_allclose(
            emb, single, rtol=1e-5, atol=1e-6
        )  # the model's embeddings are L2-normalised
    split = ensemble_split(dataset, member.config, holdout_map=HOLLAND)
    ev = evaluate_with(
        EnsembleRetriever([member], "mean"), dataset, split, member.config.eval, tmp_path / "ens1"
    )
    own = read(Path(result["runs"][holdout_name(HOLLAND)]["run"]) / "eval-last" / "metrics.json")
    for rk in ("2", "9", "18"):
        assert (
            ev["metrics"]["sets"]["val"]["maps"][HOLLAND]["radii"][rk]["recall@1"]
            == own["metrics"]["sets"]["val"]["maps"][HOLLAND]["radii"][rk]["recall@1"]
        )


def test_an_unloadable_scan_is_counted_once_and_left_out(
    study: tuple[Path, dict], tiny_world: Path, tmp_path: Path
) -> None:
    out, result = study
    world = tmp_path / "world"
    shutil.copytree(tiny_world, world)
    dataset = open_dataset(world)
    records = dataset.records[:6]
    records[2].path.write_bytes(b"\0" * 7)  # not a whole number of points: a ScanError at load time
    members = [Member.load(last(out, result, holdout_name(m))) for m in MAPS]
    emb, problems = EnsembleRetriever(members, "concat").encode(dataset, records, "ensemble")
    assert [p.token for p in problems.problems] == [records[2].token]
    assert emb.shape == (5, 32)


def test_evaluate_cli_ensemble_matches_the_study(study: tuple[Path, dict], tmp_path: Path) -> None:
    out, result = study
    ckpts = [str(last(out, result, holdout_name(m))) for m in MAPS]
    args = [
        "evaluate",
        *(a for c in ckpts for a in ("--checkpoint", c)),
        "--ensemble",
        "mean",
        "--holdout-map",
        HOLLAND,
        "--out",
        str(tmp_path / "cli"),
        "--json",
    ]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    got = read(tmp_path / "cli" / "metrics.json")
    assert (
        got["metrics"]
        == read(result["evaluations"][f"ensemble-mean on {holdout_name(HOLLAND)}"]["file"])[
            "metrics"
        ]
    )
    assert recompute_from_csv(tmp_path / "cli" / "retrievals.csv") == got["metrics"]


@pytest.mark.parametrize(
    "args, message",
    [
        (
            ["--checkpoint", "a.pt", "--checkpoint", "b.pt"],
            "2 --checkpoint options need --ensemble mean or concat",
        ),
        (["--checkpoint", "a.pt", "--holdout-map", "x"], "--holdout-map applies to --ensemble"),
        (
            ["--run", "runs/x", "--ensemble", "mean"],
            "--ensemble takes its models as --checkpoint CKPT",
        ),
        (
            [
                "--checkpoint",
                "a.pt",
                "--ensemble",
                "mean",
                "--holdout-map",
                "x",
                "--protocol",
                "lcpr",
            ],
            "does not combine with --protocol lcpr",
        ),
        (["--method", "scan-context", "--dataroot", "D", "--ensemble", "mean"], "no --ensemble"),
        (["--checkpoint", "a.pt", "--ensemble", "max"], "max"),
    ],
)
def test_evaluate_cli_refuses_mismatched_ensemble_options(
    args: list[str], message: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("COLUMNS", "250")  # error panels unwrapped
    res = CliRunner().invoke(app, ["evaluate", *args])
    assert res.exit_code == 2, res.output
    assert message in " ".join(res.output.replace("│", " ").split())


def test_test_queries_from_the_same_runs(study: tuple[Path, dict], tiny_world: Path) -> None:
    out, result = study
    got = run_holdout(LITE, tiny_world, out, maps=MAPS, overrides=OVERRIDES, query_set="test")
    assert {e["action"] for e in got["evaluations"].values()} == {"skipped"} and got[
        "query_set"
    ] == "test"
    assert got["ood"][HOLLAND]["out-of-domain"] is None  # Holland Village has no test scans
    ev = recompute_from_csv(
        Path(
            result["evaluations"][f"{holdout_name(BOSTON)} on {holdout_name(BOSTON)}"]["file"]
        ).parent
        / "retrievals.csv"
    )
    assert (
        got["ood"][BOSTON]["out-of-domain"]["n_queries"]
        == ev["sets"]["test"]["maps"][BOSTON]["n_queries"]
        > 0
    )
    assert (
        got["ood"][BOSTON]["out-of-domain"]["18"]["recall@1"]
        == ev["sets"]["test"]["maps"][BOSTON]["radii"]["18"]["recall@1"]
    )
    with pytest.raises(ConfigError, match="--query-set: expected one of val, test"):
        run_holdout(LITE, tiny_world, out, maps=MAPS, overrides=OVERRIDES, query_set="train")
    run_holdout(
        LITE, tiny_world, out, maps=MAPS, overrides=OVERRIDES
    )  # leave the study as the fixture made it
