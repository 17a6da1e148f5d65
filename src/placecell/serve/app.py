"""The localization service: FastAPI routes over a :class:`~placecell.serve.localizer.Localizer`
and a :class:`~placecell.serve.batcher.MicroBatcher`.

* ``POST /localize?k=5[&map=NAME][&format=bin]`` — the body is one scan's bytes (``bin``: the
  nuScenes ``.pcd.bin`` float32 N × 5; also ``kitti``, ``npy``, ``pcd``, ``ply``);
* ``POST /localize/batch`` — JSON ``{"scans": [{"data": base64, "format": "bin"}], "k": 5}``;
* ``GET /health``, ``/maps``, ``/metrics`` (Prometheus text), and the OpenAPI docs at ``/docs``.

Bad input is a 4xx whose ``detail`` says what was wrong and what to send instead: an empty body,
a length that is not a whole number of points, NaN or Inf, too few points, an unknown map (404),
a body over the limit (413), a missing or wrong API key (401). Nothing a client sends is a 5xx.
"""

from __future__ import annotations

import base64
import binascii
import hmac
import time
from contextlib import asynccontextmanager
from typing import Any, Literal

import numpy as np
from fastapi import FastAPI, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import JSONResponse
from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST
from pydantic import BaseModel, Field
from starlette.datastructures import Headers
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from placecell.data.points import MIN_POINTS, decode_points
from placecell.errors import ScanError
from placecell.serve.batcher import MicroBatcher
from placecell.serve.localizer import Localizer

ScanFormat = Literal["bin", "kitti", "npy", "pcd", "ply"]
DECODERS = {"bin": "nuscenes", "kitti": "kitti", "npy": "npy", "pcd": "pcd", "ply": "ply"}
MAX_BODY = 16 * 1024 * 1024
MAX_K = 100
OPEN = ("/health", "/docs", "/openapi.json", "/docs/oauth2-redirect")


class Scan(BaseModel):
    data: str = Field(description="the scan file's bytes, base64")
    format: ScanFormat = "bin"
    token: str = Field("scan", description="seeds the scan's decimation, as an index token does")


class BatchRequest(BaseModel):
    scans: list[Scan] = Field(min_length=1, max_length=64)
    k: int = Field(5, ge=1, le=MAX_K)
    map: str | None = None


class Hit(BaseModel):
    rank: int
    token: str
    map: str
    x: float
    y: float
    yaw: float
    cell_x: float
    cell_y: float
    class_id: int
    score: float


class Answer(BaseModel):
    results: list[Hit]
    matched: bool | None = Field(
        description="top-1 score at or above the map's F1max threshold (null: none stored)"
    )


class BatchAnswer(BaseModel):
    answers: list[Answer]


def _bad(status: int, what: str, fix: str) -> HTTPException:
    return HTTPException(status, detail=f"{what}; {fix}")


def create_app(
    localizer: Localizer,
    *,
    api_key: str | None = None,
    max_body: int = MAX_BODY,
    max_batch: int = 16,
    max_wait_ms: float = 5.0,
    min_points: int = MIN_POINTS,
) -> FastAPI:
    """The service for ``localizer``; ``api_key`` (when given) is required on every route but
    ``/health`` and the docs, as ``X-API-Key`` or ``Authorization: Bearer``."""
    registry = CollectorRegistry()
    requests = Counter(
        "placecell_requests",
        "requests by route and status",
        ["route", "status"],
        registry=registry,
    )
    latency = Histogram(
        "placecell_request_seconds",
        "request latency",
        ["route"],
        registry=registry,
        buckets=(0.002, 0.005, 0.01, 0.015, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5),
    )
    batch_sizes = Histogram(
        "placecell_batch_size",
        "scans per forward pass",
        registry=registry,
        buckets=(1, 2, 4, 8, 16, 32, 64),
    )
    batcher = MicroBatcher(
        localizer.embedder.embed, max_batch, max_wait_ms, on_batch=batch_sizes.observe
    )

    @asynccontextmanager
    async def lifespan(_: FastAPI):
        batcher.start()
        yield
        await batcher.stop()

    app = FastAPI(
        title="placecell",
        summary="LiDAR place recognition: where on the map was this scan taken?",
        lifespan=lifespan,
    )

    def check_map(name: str | None) -> None:
        if name is not None and name not in localizer.maps:
            raise _bad(404, f"unknown map {name!r}", f"use one of {', '.join(localizer.maps)}")

    def prepare(data: bytes, fmt: str, token: str, what: str) -> np.ndarray:
        if not data:
            raise _bad(
                400,
                f"{what} is empty",
                "send one scan's bytes (nuScenes .pcd.bin: N x 5 "
                "float32) or pick ?format=kitti|npy|pcd|ply",
            )
        try:
            points = decode_points(data, DECODERS[fmt], what, min_points)
        except ScanError as exc:
            raise _bad(422, f"{what}: {exc.problem}", _fix(fmt, min_points)) from None
        return localizer.embedder.prepare(points, token)[None]

    async def answer(inputs: np.ndarray, k: int, map_name: str | None) -> list[dict[str, Any]]:
        emb = await batcher.embed(inputs)
        return localizer.search(emb, k, map_name)

    body_schema = {
        "requestBody": {
            "required": True,
            "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
            },
        }
    }

    @app.post("/localize", response_model=Answer, openapi_extra=body_schema)
    async def localize(
        request: Request,
        k: int = Query(5, ge=1, le=MAX_K, description="places to return"),
        map: str | None = Query(None, description="search this map only"),  # noqa: A002
        format: ScanFormat = Query("bin", description="the body's scan format"),  # noqa: A002
        token: str = Query("scan", description="seeds the decimation"),
    ) -> Response:
        """One scan's bytes in the body → the top-K places and whether it is on the map."""
        check_map(map)
        with batcher.arriving():
            body = await _read(request, max_body)
            inputs = prepare(body, format, token, "the request body")
        # built from plain floats and ints as `Answer` describes it; skipping the response
        # model's validation saves about half a millisecond a request
        return JSONResponse((await answer(inputs, k, map))[0])

    @app.post("/localize/batch", response_model=BatchAnswer)
    async def localize_batch(req: BatchRequest) -> Response:
        """Several scans (base64) in one JSON request, each with its own format."""
        check_map(req.map)

        def decode_all() -> np.ndarray:
            parts = []
            for i, scan in enumerate(req.scans):
                try:
                    data = base64.b64decode(scan.data, validate=True)
                except (binascii.Error, ValueError):
                    raise _bad(
                        422, f"scans[{i}].data is not base64", "base64-encode the scan file's bytes"
                    ) from None
                parts.append(prepare(data, scan.format, scan.token, f"scans[{i}]"))
            return np.concatenate(parts)

        with batcher.arriving():
            inputs = await run_in_threadpool(decode_all)
        return JSONResponse({"answers": await answer(inputs, req.k, req.map)})

    @app.get("/health")
    async def health() -> dict[str, Any]:
        return {"status": "ok", "maps": len(localizer.maps), "scans": len(localizer.index.meta)}

    @app.get("/maps")
    async def maps() -> dict[str, Any]:
        counts = localizer.index.schema.get("counts", {})
        return {
            "maps": [
                {"name": m, "scans": counts.get(m), "threshold": localizer.thresholds.get(m)}
                for m in localizer.maps
            ]
        }

    @app.get("/metrics")
    async def metrics() -> Response:
        return Response(generate_latest(registry), media_type=CONTENT_TYPE_LATEST)

    app.add_middleware(_Guard, api_key=api_key, max_body=max_body, metrics=(requests, latency))
    return app


class _Guard:
    """The API key, the body limit and the request metrics, as plain ASGI middleware
    (Starlette's ``BaseHTTPMiddleware`` re-wraps every chunk of a streamed 0.7 MB scan)."""

    def __init__(
        self, app: ASGIApp, api_key: str | None, max_body: int, metrics: tuple[Any, Any]
    ) -> None:
        self.app, self.api_key, self.max_body = app, api_key, max_body
        self.requests, self.latency = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        t0 = time.perf_counter()
        route = scope["path"]
        headers = Headers(scope=scope)
        status = [500]

        async def send_seen(message: Message) -> None:
            if message["type"] == "http.response.start":
                status[0] = message["status"]
            await send(message)

        size = headers.get("content-length")
        handler: ASGIApp = self.app
        if self.api_key and route not in OPEN and not _authorised(headers, self.api_key):
            handler = JSONResponse(
                {"detail": "missing or wrong API key; send it as the X-API-Key header"}, 401
            )
        elif size is not None and size.isdigit() and int(size) > self.max_body:
            handler = JSONResponse({"detail": _too_large(int(size), self.max_body)}, 413)
        try:
            await handler(scope, receive, send_seen)
        finally:  # a failure inside still counts, as the 500 it becomes
            if route.startswith("/localize"):
                self.requests.labels(route, str(status[0])).inc()
                self.latency.labels(route).observe(time.perf_counter() - t0)


def _authorised(headers: Headers, key: str) -> bool:
    given = headers.get("x-api-key") or ""
    auth = headers.get("authorization") or ""
    if not given and auth.lower().startswith("bearer "):
        given = auth[7:]
    return hmac.compare_digest(given.encode(), key.encode())


def _too_large(size: int, limit: int) -> str:
    return (
        f"the body is {size:,} bytes, over the limit of {limit:,}; send one scan per "
        "request (an HDL-32E sweep is about 0.7 MB) or raise --max-body-mb"
    )


async def _read(request: Request, limit: int) -> bytes:
    """The body, refused with 413 as soon as it passes ``limit`` (chunked uploads included)."""
    chunks, size = [], 0
    async for chunk in request.stream():
        size += len(chunk)
        if size > limit:
            raise HTTPException(413, detail=_too_large(size, limit))
        chunks.append(chunk)
    return b"".join(chunks)


def _fix(fmt: str, min_points: int) -> str:
    layout = {
        "bin": "N x 5 little-endian float32 (x, y, z, intensity, ring), as nuScenes .pcd.bin",
        "kitti": "N x 4 little-endian float32 (x, y, z, reflectance), as KITTI .bin",
    }.get(fmt, f"a {fmt} file with x, y, z columns")
    return f"send {layout}, finite values, at least {min_points} points"
