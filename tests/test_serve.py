"""``placecell serve``: a real uvicorn server process on a free loopback port. Its answers equal
``placecell localize --json``, concurrent requests each get their own answer, every bad input
gets a 4xx with a message (never a 5xx), the API key is enforced, and /metrics counts."""

from __future__ import annotations

import base64
import json
import os
import socket
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import make_loop_world, tiny_config
from placecell.cli import app
from placecell.evaluation.evaluate import evaluate_checkpoint
from placecell.training.loop import train

KEY = "test-key"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("serve")
    world = make_loop_world(root / "world")
    run = train(tiny_config(world, root / "runs", "train.epochs=1", "train.val_every=0"))
    ckpt = run / "checkpoints" / "last.pt"
    evaluate_checkpoint(ckpt, out_dir=root / "eval")
    index = root / "eval" / "index"
    port = free_port()
    env = {**os.environ, "PLACECELL_API_KEY": KEY, "OMP_NUM_THREADS": "1"}
    cmd = [
        sys.executable,
        "-m",
        "placecell.cli",
        "serve",
        "--index",
        str(index),
        "--checkpoint",
        str(ckpt),
        "--port",
        str(port),
        "--max-body-mb",
        "0.05",
        "--threads",
        "1",
    ]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}"
    try:
        for _ in range(300):
            try:
                if httpx.get(f"{url}/health", timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.1)
            if proc.poll() is not None:
                raise RuntimeError(proc.stdout.read().decode())
        yield url, world, index, ckpt
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def post(url: str, body: bytes, **params) -> httpx.Response:
    return httpx.post(
        f"{url}/localize", content=body, params=params, headers={"X-API-Key": KEY}, timeout=30
    )


def scan_files(world: Path) -> list[Path]:
    return sorted(world.glob("*.npy"))


def test_localize_agrees_with_the_command(served):
    url, world, index, ckpt = served
    scan = scan_files(world)[5]
    res = CliRunner().invoke(
        app,
        [
            "localize",
            str(scan),
            "--index",
            str(index),
            "--checkpoint",
            str(ckpt),
            "--k",
            "3",
            "--json",
        ],
    )
    assert res.exit_code == 0, res.output
    want = json.loads(res.output)
    got = post(url, scan.read_bytes(), k=3, format="npy", token=scan.name)
    assert got.status_code == 200, got.text
    body = got.json()
    assert [h["token"] for h in body["results"]] == [h["token"] for h in want["results"]]
    assert np.allclose(
        [h["score"] for h in body["results"]], [h["score"] for h in want["results"]], atol=1e-5
    )
    assert body["matched"] == want["matched"] and isinstance(body["matched"], bool)
    # the same scan as nuScenes bytes (N x 5 float32), the default format
    points = np.load(scan).astype("<f4")
    five = np.concatenate([points, np.zeros((len(points), 1), "<f4")], 1)[:, :5]
    as_bin = post(url, five.tobytes(), k=3, token=scan.name)
    assert as_bin.status_code == 200 and len(as_bin.json()["results"]) == 3


def test_concurrent_requests_each_get_their_own_answer(served):
    url, world, *_ = served
    scans = scan_files(world)[:16]
    serial = [post(url, s.read_bytes(), k=2, format="npy", token=s.name).json() for s in scans]
    with ThreadPoolExecutor(8) as pool:
        together = list(
            pool.map(
                lambda s: post(url, s.read_bytes(), k=2, format="npy", token=s.name).json(), scans
            )
        )
    assert [a["results"][0]["token"] for a in together] == [
        a["results"][0]["token"] for a in serial
    ]
    assert np.allclose(
        [a["results"][0]["score"] for a in together],
        [a["results"][0]["score"] for a in serial],
        atol=1e-5,
    )
    batch = httpx.post(
        f"{url}/localize/batch",
        json={
            "k": 2,
            "scans": [
                {
                    "data": base64.b64encode(s.read_bytes()).decode(),
                    "format": "npy",
                    "token": s.name,
                }
                for s in scans[:4]
            ],
        },
        headers={"X-API-Key": KEY},
        timeout=30,
    )
    assert batch.status_code == 200
    assert [a["results"][0]["token"] for a in batch.json()["answers"]] == [
        a["results"][0]["token"] for a in serial[:4]
    ]
    metrics = httpx.get(f"{url}/metrics", headers={"X-API-Key": KEY}).text
    assert "placecell_batch_size_count" in metrics and "placecell_requests_total" in metrics
    sizes = [line for line in metrics.splitlines() if line.startswith("placecell_batch_size_sum")]
    count = [line for line in metrics.splitlines() if line.startswith("placecell_batch_size_count")]
    assert float(sizes[0].split()[-1]) > float(count[0].split()[-1])  # some passes batched


@pytest.mark.parametrize(
    "body,params,status,words",
    [
        (b"", {}, 400, "empty"),
        (b"\x00" * 21, {}, 422, "not a multiple of 20"),
        (np.full((100, 5), np.nan, "<f4").tobytes(), {}, 422, "non-finite"),
        (np.ones((10, 5), "<f4").tobytes(), {}, 422, "too few points"),
        (np.ones((100, 5), "<f4").tobytes(), {"map": "atlantis"}, 404, "unknown map"),
        (b"\x00" * 60_000, {}, 413, "over the limit"),
        (b"not a pcd file", {"format": "pcd"}, 422, "send"),
        (np.ones((100, 5), "<f4").tobytes(), {"k": 0}, 422, "k"),
    ],
)
def test_bad_input_gets_a_clear_4xx(served, body, params, status, words):
    url, *_ = served
    res = post(url, body, **params)
    assert res.status_code == status, res.text
    assert words in json.dumps(res.json())


def test_api_key_and_open_routes(served):
    url, *_ = served
    assert httpx.post(f"{url}/localize", content=b"x").status_code == 401
    wrong = httpx.get(f"{url}/maps", headers={"X-API-Key": "nope"})
    assert wrong.status_code == 401 and "API key" in wrong.json()["detail"]
    maps = httpx.get(f"{url}/maps", headers={"Authorization": f"Bearer {KEY}"}).json()["maps"]
    assert {m["name"] for m in maps} == {"loop-a", "loop-b"}
    assert all(m["threshold"] is not None for m in maps)
    assert httpx.get(f"{url}/health").json()["status"] == "ok"
    assert httpx.get(f"{url}/openapi.json").json()["paths"]["/localize"]["post"]


def test_a_model_of_another_index_refuses_to_start(served, tmp_path):
    url, world, index, ckpt = served
    other = train(
        tiny_config(world, tmp_path, "train.epochs=1", "train.val_every=0", "train.seed=7")
    )
    res = CliRunner().invoke(
        app,
        ["serve", "--index", str(index), "--checkpoint", str(other / "checkpoints" / "last.pt")],
    )
    assert res.exit_code != 0 and "was built with model" in str(res.exception)


def test_the_exported_model_serves_the_same_places(served, tmp_path):
    _, world, index, ckpt = served
    from placecell.data.points import load_points
    from placecell.serve.export import export_model
    from placecell.serve.localizer import Localizer, answers, exported_embedder, torch_embedder

    onnx = Localizer(exported_embedder(export_model(ckpt, tmp_path / "m.onnx")), index)
    eager = Localizer(torch_embedder(ckpt), index)
    scans = [(load_points(p, "npy"), p.name) for p in scan_files(world)[:6]]
    a, b = answers(onnx, scans, 3), answers(eager, scans, 3)
    assert [x["results"][0]["token"] for x in a] == [x["results"][0]["token"] for x in b]
    assert [x["matched"] for x in a] == [x["matched"] for x in b]


def test_schemathesis_finds_no_server_error(served):
    """Property-based requests from the OpenAPI schema (a few hundred in all): never a 5xx."""
    import schemathesis
    from hypothesis import HealthCheck, given, settings

    url, *_ = served
    schema = schemathesis.openapi.from_url(f"{url}/openapi.json")
    checked = []
    for result in schema.get_all_operations():
        operation = result.ok()

        @settings(
            max_examples=60,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            database=None,
            derandomize=True,
        )
        @given(case=operation.as_strategy())
        def no_5xx(case) -> None:
            for headers in ({"X-API-Key": KEY}, {}):
                res = case.call(base_url=url, headers=headers, timeout=30)
                assert res.status_code < 500, (case.path, res.status_code, res.text[:300])

        no_5xx()
        checked.append(operation.label)
    assert {"POST /localize", "POST /localize/batch", "GET /maps"} <= set(checked)
