"""Partial FC sharded over 2 CPU ranks (torchrun, gloo) equals the one-process head on the
same batch.

The test launches this file under ``torchrun --nproc_per_node 2``; each rank writes its loss,
embedding gradient, sample and shard to ``rank<r>.pt``, and the test compares them with a
one-process head (no process group) fed the concatenated batch.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import torch

from helpers import launch_two_ranks, restricted_reference
from placecell.models.partial_fc import PartialFCHead, RowAdam, reshard
from placecell.models.partial_fc.scale_layouts import grid_layout

DIM, C, SIZES = 16, 601, (5, 3)  # unequal batches on the two ranks; C odd: shards of 301 and 300
CASES = [("none", 1.0), ("cosface", 1.0), ("arcface", 1.0), ("none", 0.3), ("arcface", 0.3)]


def global_batch() -> tuple[torch.Tensor, torch.Tensor]:
    """8 samples; some targets neighbour each other across the shard boundary (class ~300)."""
    space = grid_layout(C, maps=2, seed=1)
    nb = torch.as_tensor(space.neighbour_table(1))
    g = torch.Generator().manual_seed(0)
    labels = torch.randint(0, C, (sum(SIZES),), generator=g)
    labels[0] = 300
    labels[5] = nb[300][nb[300] >= 0][0]  # a neighbour of sample 0's class, held by rank 1's batch
    labels[1] = nb[300][nb[300] >= 0][-1]
    return torch.randn(sum(SIZES), DIM, generator=g), labels


def make_head(margin: str, rate: float, group=None) -> PartialFCHead:
    space = grid_layout(C, maps=2, seed=1)
    return PartialFCHead(
        DIM, C, space.neighbour_table(1), margin=margin, sample_rate=rate, seed=2, group=group
    )


def worker(out: Path) -> None:
    import torch.distributed as dist

    dist.init_process_group("gloo")
    rank = dist.get_rank()
    emb, labels = global_batch()
    lo = sum(SIZES[:rank])
    mine = slice(lo, lo + SIZES[rank])
    results = []
    for margin, rate in CASES:
        head = make_head(margin, rate)
        opt = RowAdam(head, lr=0.01)
        e = emb[mine].clone().requires_grad_()
        loss = head(e, labels[mine])
        loss.backward()
        ids, grad_rows = head.last_class_ids.clone(), head.last_batch.rows.grad.clone()
        opt.step()
        results.append(
            {
                "loss": loss.detach(),
                "emb_grad": e.grad,
                "ids": ids,
                "grad_rows": grad_rows,
                "state": head.state_dict(),
            }
        )
    torch.save(results, out / f"rank{rank}.pt")
    dist.destroy_process_group()


def test_two_gloo_ranks_match_one_process(tmp_path: Path) -> None:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(Path(__file__).parent)}
    launch_two_ranks(Path(__file__), str(tmp_path), env=env)
    ranks = [torch.load(tmp_path / f"rank{r}.pt") for r in range(2)]
    emb, labels = global_batch()
    for case, (margin, rate) in enumerate(CASES):
        got = [ranks[r][case] for r in range(2)]
        single = make_head(margin, rate)
        assert got[0]["state"]["class_start"] == 0 and got[1]["state"]["class_start"] == 301
        assert torch.equal(got[0]["loss"], got[1]["loss"])  # every rank reports the global loss
        grad_e = torch.cat([got[0]["emb_grad"], got[1]["emb_grad"]]) / 2  # ranks carry W × ∂L/∂e
        if rate == 1.0:
            opt = RowAdam(single, lr=0.01)
            e = emb.clone().requires_grad_()
            loss = single(e, labels)
            loss.backward()
            grad_rows = single.last_batch.rows.grad.clone()
            opt.step()
            torch.testing.assert_close(got[0]["loss"], loss.detach(), rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(grad_e, e.grad, rtol=1e-4, atol=1e-6)
            torch.testing.assert_close(
                torch.cat([g["grad_rows"] for g in got]), grad_rows, rtol=1e-4, atol=1e-6
            )
            # after one Adam step the two shards, re-sharded to one, are the one-process head
            joined = reshard(reshard([g["state"] for g in got], 3), 1)[0]
            for key, tensor in single.state_dict()["rows"].items():
                torch.testing.assert_close(joined["rows"][key], tensor, rtol=1e-5, atol=1e-6)
        else:
            # sampled: the loss is the masked CE over the union of both shards' samples
            ids = torch.cat([g["ids"] for g in got])
            assert set(labels.tolist()) <= set(ids.tolist())
            ref_loss, ref_e, ref_w, _ = restricted_reference(
                single.weight, single.bias, single.neighbours, ids, emb, labels, margin
            )
            torch.testing.assert_close(got[0]["loss"], ref_loss, rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(grad_e, ref_e, rtol=1e-4, atol=1e-6)
            rows_grad = torch.cat([g["grad_rows"] for g in got])[:, :DIM]
            torch.testing.assert_close(rows_grad, ref_w, rtol=1e-4, atol=1e-6)


if __name__ == "__main__":
    worker(Path(sys.argv[1]))
