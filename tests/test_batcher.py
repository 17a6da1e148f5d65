"""The service's micro-batcher: a lone request never waits for company, requests on their way
are waited for (at most the bound), queued requests share one forward pass, and every request
gets its own rows back."""

from __future__ import annotations

import asyncio

import numpy as np

from placecell.serve.batcher import MicroBatcher


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, timeout=30))


def doubling(batches: list[int]) -> MicroBatcher:
    """A batcher whose model doubles its inputs and records every batch size, waiting up to
    an hour: any test that finishes did not wait for the bound."""
    return MicroBatcher(
        lambda x: 2 * x, max_batch=8, max_wait_ms=3_600_000, on_batch=batches.append
    )


def test_a_lone_request_does_not_wait_for_the_bound() -> None:
    batches: list[int] = []

    async def main() -> np.ndarray:
        b = doubling(batches)
        b.start()
        try:
            return await b.embed(np.ones((1, 3)))
        finally:
            await b.stop()

    assert np.array_equal(run(main()), 2 * np.ones((1, 3)))
    assert batches == [1]


def test_a_request_on_its_way_joins_the_batch() -> None:
    batches: list[int] = []

    async def main() -> tuple[np.ndarray, np.ndarray]:
        b = doubling(batches)
        b.start()

        async def late() -> np.ndarray:
            with b.arriving():  # still "decoding" when the first request is queued
                await asyncio.sleep(0.05)
                inputs = np.full((2, 3), 5.0)
            return await b.embed(inputs)

        try:
            task = asyncio.create_task(late())
            await asyncio.sleep(0)  # let it announce itself
            first = await b.embed(np.ones((1, 3)))
            return first, await task
        finally:
            await b.stop()

    first, second = run(main())
    assert batches == [3]  # one forward pass for both
    assert np.array_equal(first, 2 * np.ones((1, 3)))
    assert np.array_equal(second, np.full((2, 3), 10.0))


def test_queued_requests_share_a_pass_up_to_max_batch() -> None:
    batches: list[int] = []

    async def main() -> list[np.ndarray]:
        b = doubling(batches)
        jobs = [asyncio.create_task(b.embed(np.full((1, 2), float(i)))) for i in range(11)]
        await asyncio.sleep(0)  # all eleven queued before the worker starts
        b.start()
        try:
            return await asyncio.gather(*jobs)
        finally:
            await b.stop()

    out = run(main())
    assert batches == [8, 3]
    assert [float(o[0, 0]) for o in out] == [2.0 * i for i in range(11)]
