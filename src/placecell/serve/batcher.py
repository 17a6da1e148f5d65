"""Micro-batching: concurrent requests share one forward pass, with a bounded wait.

Each request puts its prepared scans on a queue and awaits its future. One worker task takes the
first waiting request and every request already queued behind it, up to ``max_batch`` scans.
It waits for more, at most ``max_wait_ms`` after the first, only while requests are on their way
(announced with :meth:`MicroBatcher.arriving`, still reading or decoding their scans), so a lone
request never waits. Then it runs the model once on the batch in a worker thread (the event loop
keeps accepting requests) and hands every request its own rows. Requests that come while the
model runs form the next batch.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, field

import numpy as np


@dataclass
class _Job:
    inputs: np.ndarray  # (n, ...) prepared scans of one request
    future: asyncio.Future = field(repr=False)


class MicroBatcher:
    """``await batcher.embed(inputs)`` → that request's embeddings, computed in shared batches."""

    def __init__(
        self,
        embed: Callable[[np.ndarray], np.ndarray],
        max_batch: int = 16,
        max_wait_ms: float = 5.0,
        on_batch: Callable[[int], None] | None = None,
    ) -> None:
        self.embed_fn = embed
        self.max_batch = max(1, int(max_batch))
        self.max_wait = max(0.0, float(max_wait_ms)) / 1e3
        self.on_batch = on_batch
        self.queue: asyncio.Queue[_Job] = asyncio.Queue()
        self.pool = ThreadPoolExecutor(1, thread_name_prefix="placecell-model")
        self.task: asyncio.Task | None = None
        self.on_the_way = 0

    @contextmanager
    def arriving(self) -> Iterator[None]:
        """Around a request's reading and decoding: the worker may wait for it to join."""
        self.on_the_way += 1
        try:
            yield
        finally:
            self.on_the_way -= 1

    def start(self) -> None:
        self.task = asyncio.get_running_loop().create_task(self._run())

    async def stop(self) -> None:
        if self.task is not None:
            self.task.cancel()
            await asyncio.gather(self.task, return_exceptions=True)
        self.pool.shutdown(wait=False, cancel_futures=True)

    async def embed(self, inputs: np.ndarray) -> np.ndarray:
        future = asyncio.get_running_loop().create_future()
        await self.queue.put(_Job(inputs, future))
        return await future

    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            jobs = [await self.queue.get()]
            size, deadline = len(jobs[0].inputs), time.monotonic() + self.max_wait
            while size < self.max_batch:
                if self.queue.empty():
                    left = deadline - time.monotonic()
                    if self.on_the_way == 0 or left <= 0:
                        break
                    try:
                        job = await asyncio.wait_for(self.queue.get(), left)
                    except TimeoutError:
                        break
                else:
                    job = self.queue.get_nowait()
                jobs.append(job)
                size += len(job.inputs)
            batch = np.concatenate([j.inputs for j in jobs])
            try:
                emb = await loop.run_in_executor(self.pool, self.embed_fn, batch)
            except Exception as exc:  # noqa: BLE001 - each waiting request gets the error
                for j in jobs:
                    if not j.future.done():
                        j.future.set_exception(exc)
                continue
            if self.on_batch is not None:
                self.on_batch(len(batch))
            start = 0
            for j in jobs:
                if not j.future.done():
                    j.future.set_result(emb[start : start + len(j.inputs)])
                start += len(j.inputs)
