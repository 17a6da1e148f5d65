"""``placecell view``: an evaluation's retrievals as an interactive page (file or served)."""

from __future__ import annotations

from pathlib import Path

import typer

from placecell.cli.app import app


@app.command(
    epilog="Examples:  placecell view runs/latest/eval-best --out page.html  |  "
    "placecell view runs/cls/eval-last --compare runs/con/eval-last --serve --port 8001"
)
def view(
    eval_dir: Path = typer.Argument(..., help="Evaluation folder (retrievals.csv, metrics.json)."),
    out: Path | None = typer.Option(None, "--out", help="Write one self-contained HTML file."),
    compare: Path | None = typer.Option(
        None, "--compare", help="A second evaluation of the same queries, to compare against."
    ),
    serve: bool = typer.Option(False, "--serve", help="Serve the page over HTTP instead."),
    host: str = typer.Option("127.0.0.1", "--host"),
    port: int = typer.Option(8001, "--port", min=0, max=65535),
    images: bool = typer.Option(True, "--images/--no-images", help="BEV pictures of the scans."),
    screenshot: Path | None = typer.Option(
        None,
        "--screenshot",
        help="With --out: also save a PNG of the page with its first "
        "query picked (Playwright and a chromium on PATH).",
    ),
) -> None:
    """Per map: the database trajectory and the queries coloured by hit or miss at the chosen
    radius; click a query for its top-K on the map, distances, scores and BEV pictures."""
    from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

    from placecell.console import info
    from placecell.serve.view import page_data, render_page, write_page

    if (out is None) == (not serve):
        raise typer.BadParameter("give --out PAGE.html or --serve")
    if out is not None:
        write_page(eval_dir, out, compare, images)
        info(f"[green]{out}[/green]: open it in a browser")
        if screenshot is not None:
            from placecell.serve.view import take_screenshot

            take_screenshot(out, screenshot)
            info(f"[green]{screenshot}[/green]: the page with its first query picked")
        return
    page = render_page(page_data(eval_dir, compare, images)).encode("utf-8")

    class Page(BaseHTTPRequestHandler):
        def do_GET(self) -> None:  # noqa: N802 - the http.server hook
            if self.path not in ("/", "/index.html"):
                self.send_error(404, "the viewer has one page: /")
                return
            self.send_response(200)
            self.send_header("Content-Type", "text/html; charset=utf-8")
            self.send_header("Content-Length", str(len(page)))
            self.end_headers()
            self.wfile.write(page)

        def log_message(self, *args: object) -> None:
            return

    server = ThreadingHTTPServer((host, port), Page)
    info(f"viewer at http://{host}:{server.server_port}/ (Ctrl-C stops it)")
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass
    finally:
        server.server_close()
