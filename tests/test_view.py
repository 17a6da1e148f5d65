"""``placecell view`` in a real browser: Debian's chromium driven by Playwright loads the page
(as a file, and served over loopback), picks a query, and the panel shows the top-1 that
retrievals.csv holds for it."""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from typer.testing import CliRunner

from helpers import make_loop_world, tiny_config
from placecell.cli import app
from placecell.evaluation.evaluate import evaluate_checkpoint
from placecell.evaluation.retrievals_csv import read_csv
from placecell.training.loop import train

CHROMIUM = os.environ.get("PLACECELL_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"


@pytest.fixture(scope="module")
def evaluations(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("view")
    world = make_loop_world(root / "world")
    a = train(tiny_config(world, root / "a", "train.epochs=1", "train.val_every=0"))
    b = train(tiny_config(world, root / "b", "train.epochs=1", "train.val_every=0", "train.seed=3"))
    evaluate_checkpoint(a / "checkpoints" / "last.pt", out_dir=root / "eval-a")
    evaluate_checkpoint(b / "checkpoints" / "last.pt", out_dir=root / "eval-b")
    return root / "eval-a", root / "eval-b"


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).is_file():
        pytest.fail(f"no chromium at {CHROMIUM}: `make test` installs Debian's chromium (apt)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        yield b
        b.close()


def top1_of(eval_dir: Path) -> dict[str, str]:
    ret, _ = read_csv((eval_dir / "retrievals.csv").read_text())
    return {t: tokens[0] for t, tokens in zip(ret.query_token, ret.db_token)}


def check_page(browser, url: str, eval_dir: Path, shot: Path) -> None:
    page = browser.new_page(viewport={"width": 1400, "height": 800})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(url)
    items = page.locator("#list li")
    assert items.count() > 0
    items.nth(1).click()
    token = page.locator("#query-token").text_content()
    assert page.locator("#top1-token").text_content() == top1_of(eval_dir)[token]
    assert page.locator("#pictures img").count() >= 2  # the query and its top-1 as BEV
    page.select_option("#radius", "2")
    page.select_option("#set", "val")
    page.select_option("#filter", "fail")
    for li in page.locator("#list li").all():
        assert "miss" in (li.get_attribute("class") or "")
    page.screenshot(path=str(shot))
    assert shot.stat().st_size > 10_000 and not errors, errors
    page.close()


def test_the_page_shows_the_top1_of_retrievals_csv(evaluations, browser, tmp_path):
    a, b = evaluations
    out = tmp_path / "page.html"
    res = CliRunner().invoke(app, ["view", str(a), "--compare", str(b), "--out", str(out)])
    assert res.exit_code == 0, res.output
    check_page(browser, out.as_uri(), a, tmp_path / "view.png")
    page = browser.new_page()
    page.goto(out.as_uri())
    page.select_option("#filter", "a_not_b")  # comparing two evaluations
    page.close()


def test_the_served_page(evaluations, browser, tmp_path):
    a, _ = evaluations
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "placecell.cli",
            "view",
            str(a),
            "--serve",
            "--port",
            str(port),
            "--no-images",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    url = f"http://127.0.0.1:{port}/"
    try:
        for _ in range(200):
            try:
                if httpx.get(url, timeout=1).status_code == 200:
                    break
            except httpx.TransportError:
                time.sleep(0.1)
        assert httpx.get(url + "nothing").status_code == 404
        page = browser.new_page()
        page.goto(url)
        page.locator("#list li").first.click()
        token = page.locator("#query-token").text_content()
        assert page.locator("#top1-token").text_content() == top1_of(a)[token]
        page.close()
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def test_a_folder_that_is_no_evaluation(tmp_path):
    res = CliRunner().invoke(app, ["view", str(tmp_path), "--out", str(tmp_path / "p.html")])
    assert res.exit_code != 0 and "evaluation folder" in str(res.exception)
