"""Partial FC on one process: equal to the dense
head + MaskedCrossEntropy, lazy rows, checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from helpers import restricted_reference
from placecell.losses import MaskedCrossEntropy
from placecell.models.decoders import LinearHead, NormalizedHead
from placecell.models.partial_fc import PartialFCHead, RowAdam, RowSGD, reshard, shard_range
from placecell.models.partial_fc.scale_layouts import grid_layout

DIM, C = 16, 600


@pytest.fixture(scope="module")
def space():
    return grid_layout(C, maps=2, seed=1)


def neighbour_batch(space, n: int = 12, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Embeddings and labels where some targets are each other's neighbours, and one repeats."""
    g = torch.Generator().manual_seed(seed)
    nb = torch.as_tensor(space.neighbour_table(1))
    labels = torch.randint(0, C, (n,), generator=g)
    labels[1] = nb[labels[0]][nb[labels[0]] >= 0][0]  # sample 1's class neighbours sample 0's
    labels[3] = nb[labels[2]][nb[labels[2]] >= 0][-1]
    labels[5] = labels[4]
    return torch.randn(n, DIM, generator=g), labels


def dense_twin(head: PartialFCHead) -> torch.nn.Module:
    """The dense head with the same weights: LinearHead (margin none) or NormalizedHead."""
    dense = (
        LinearHead(DIM, head.num_classes)
        if head.margin == "none"
        else NormalizedHead(DIM, head.num_classes)
    )
    with torch.no_grad():
        dense.weight.copy_(head.weight)
        if head.has_bias:
            dense.bias.copy_(head.bias)
    return dense


@pytest.mark.parametrize("margin", ["none", "cosface", "arcface"])
def test_full_sample_equals_dense_head_and_masked_ce(space, margin) -> None:
    nb = space.neighbour_table(1)
    head = PartialFCHead(DIM, C, nb, margin=margin, seed=3)
    dense = dense_twin(head)
    emb, labels = neighbour_batch(space)
    e1, e2 = emb.clone().requires_grad_(), emb.clone().requires_grad_()
    loss = head(e1, labels)
    loss.backward()
    ref = MaskedCrossEntropy(nb, margin=margin)(dense(e2), labels)
    ref.backward()
    grad_rows = head.last_batch.rows.grad
    torch.testing.assert_close(loss, ref, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(e1.grad, e2.grad, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(grad_rows[:, :DIM], dense.weight.grad, rtol=1e-4, atol=1e-6)
    if margin == "none":
        torch.testing.assert_close(grad_rows[:, DIM], dense.bias.grad, rtol=1e-4, atol=1e-7)
    assert head.last_class_ids.tolist() == list(range(C))


@pytest.mark.parametrize(
    "kind, kwargs",
    [
        ("adam", {}),
        ("adam", {"weight_decay": 0.01}),
        ("adamw", {"weight_decay": 0.05}),
        ("sgd", {"momentum": 0.9, "weight_decay": 1e-3}),
        ("nesterov", {"momentum": 0.9, "nesterov": True}),
    ],
)
def test_row_optimisers_equal_torch_optimisers_when_every_row_is_sampled(
    space, kind, kwargs
) -> None:
    head = PartialFCHead(DIM, C, space.neighbour_table(1), seed=4)
    dense = dense_twin(head)
    if kind in ("adam", "adamw"):
        row_opt = RowAdam(head, lr=0.01, decoupled=kind == "adamw", **kwargs)
        torch_type = torch.optim.AdamW if kind == "adamw" else torch.optim.Adam
        torch_opt = torch_type(dense.parameters(), lr=0.01, **kwargs)
    else:
        row_opt = RowSGD(head, lr=0.05, **kwargs)
        torch_opt = torch.optim.SGD(dense.parameters(), lr=0.05, **kwargs)
    loss_fn = MaskedCrossEntropy(space.neighbour_table(1))
    for step in range(3):
        emb, labels = neighbour_batch(space, seed=step)
        head(emb, labels).backward()
        row_opt.step()
        torch_opt.zero_grad()
        loss_fn(dense(emb), labels).backward()
        torch_opt.step()
    torch.testing.assert_close(head.weight, dense.weight.detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(head.bias, dense.bias.detach(), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("margin", ["none", "arcface"])
def test_sampled_loss_is_masked_ce_over_the_sample(space, margin) -> None:
    nb = space.neighbour_table(1)
    head = PartialFCHead(DIM, C, nb, margin=margin, sample_rate=0.2, seed=5)
    emb, labels = neighbour_batch(space)
    e = emb.clone().requires_grad_()
    loss = head(e, labels)
    loss.backward()
    ids = head.last_class_ids
    assert set(labels.tolist()) <= set(ids.tolist())  # every positive is in the sample
    assert 0.1 * C < len(ids) < 0.35 * C
    ref_loss, ref_e, ref_w, _ = restricted_reference(
        head.weight, head.bias, nb, ids, emb, labels, margin
    )
    torch.testing.assert_close(loss, ref_loss, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(e.grad, ref_e, rtol=1e-4, atol=1e-6)
    torch.testing.assert_close(head.last_batch.rows.grad[:, :DIM], ref_w, rtol=1e-4, atol=1e-6)


def test_another_samples_positive_is_masked_when_it_neighbours_the_target(space) -> None:
    nb = space.neighbour_table(1)
    a = 100
    b = int(nb[a][nb[a] >= 0][0])
    head = PartialFCHead(DIM, C, nb, sample_rate=0.05, seed=6, bias=False)
    e = torch.zeros(2, DIM)
    e[0, 0], e[1, 1] = 1.0, 1.0  # orthogonal embeddings
    with torch.no_grad():
        head.weight[b, 0] = 50.0  # b would dominate sample 0's softmax if it were a negative there
    loss = head(e, torch.tensor([a, b]))
    loss.backward()
    sample = head.last_class_ids.tolist()
    grad_b = head.last_batch.rows.grad[sample.index(b)]
    # ∂L/∂w_b = ((p_0b) e_0 + (p_1b - 1) e_1) / 2: masked for sample 0, so nothing along e_0.
    assert float(grad_b[0]) == 0.0 and float(grad_b[1]) < 0.0
    assert float(loss.detach()) < 10.0


def test_hard_negatives_are_the_ring_just_outside_the_mask(space) -> None:
    head = PartialFCHead.from_space(
        space, DIM, radius=1, hard_negatives=True, sample_rate=0.01, seed=7
    )
    emb, labels = neighbour_batch(space)
    head(emb, labels)
    ids = set(head.last_class_ids.tolist())
    cells = space.cells
    for t in labels.tolist():
        cheb = np.abs(cells[:, :2] - cells[t, :2]).max(axis=1)
        ring = np.flatnonzero((cheb == 2) & (cells[:, 2] == cells[t, 2]))
        assert len(ring) > 0 and set(ring.tolist()) <= ids
    head.train(False)
    head(emb, labels)
    assert len(head.last_class_ids) == C  # eval: the exact loss over every row


def adam_first_step(rows: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
    """torch.optim.Adam's first update of fresh parameters ``rows`` (lr 0.01)."""
    p = torch.nn.Parameter(rows.clone())
    p.grad = grad.clone()
    torch.optim.Adam([p], lr=0.01).step()
    return p.detach()


def test_rows_are_updated_lazily_with_their_own_step_counts(space) -> None:
    head = PartialFCHead(DIM, C, space.neighbour_table(1), sample_rate=0.1, seed=8)
    opt = RowAdam(head, lr=0.01)
    first_rows = head.rows.clone()
    emb, labels = neighbour_batch(space, seed=0)
    head(emb, labels).backward()
    s1 = head.last_class_ids.clone()
    g1 = head.last_batch.rows.grad.clone()
    opt.step()
    untouched = torch.ones(C, dtype=torch.bool)
    untouched[s1] = False
    assert torch.equal(head.rows[untouched], first_rows[untouched])
    assert (
        head.slot("exp_avg")[untouched].abs().sum() == 0 and head.slot("step")[untouched].sum() == 0
    )
    assert head.slot("step")[s1].eq(1).all()
    torch.testing.assert_close(head.rows[s1], adam_first_step(first_rows[s1], g1))
    snapshot = head.rows.clone()
    emb, labels = neighbour_batch(space, seed=1)
    head(emb, labels).backward()
    s2, g2 = head.last_class_ids.clone(), head.last_batch.rows.grad.clone()
    opt.step()
    new = ~torch.isin(s2, s1)  # rows first sampled now get Adam's first step too (per-row count)
    assert new.any()
    torch.testing.assert_close(head.rows[s2[new]], adam_first_step(snapshot[s2[new]], g2[new]))
    assert head.slot("step")[s2[~new]].eq(2).all()


def test_row_optimiser_is_driven_by_torch_lr_schedulers(space) -> None:
    head = PartialFCHead(DIM, C, space.neighbour_table(1), seed=12)
    opt = RowAdam(head, lr=0.02)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda step: 0.5)
    before = head.rows.clone()
    emb, labels = neighbour_batch(space)
    head(emb, labels).backward()
    grad = head.last_batch.rows.grad.clone()
    opt.step()
    sched.step()
    assert opt.param_groups[0]["lr"] == pytest.approx(0.01)
    torch.testing.assert_close(
        head.rows, adam_first_step(before, grad)
    )  # the scheduled 0.01, not 0.02


def test_adam_state_is_within_8_kib_per_class_at_512d() -> None:
    head = PartialFCHead(512, 1000, torch.full((1000, 8), -1), margin="cosface")
    RowAdam(head)
    assert head.state_bytes() / 1000 == 512 * 4 * 3 + 4  # weights + 2 moments + int32 step
    assert head.state_bytes() / 1000 <= 8 * 1024


def test_sampling_is_seeded_and_resumes_from_a_checkpoint(space) -> None:
    def run(head, opt, steps):
        out = []
        for s in steps:
            emb, labels = neighbour_batch(space, seed=s)
            head(emb, labels).backward()
            opt.step()
            out.append(head.last_class_ids.clone())
        return out

    nb = space.neighbour_table(1)
    a = PartialFCHead(DIM, C, nb, sample_rate=0.1, seed=9)
    b = PartialFCHead(DIM, C, nb, sample_rate=0.1, seed=9)
    opt_a, opt_b = RowAdam(a), RowAdam(b)
    ref = run(a, opt_a, range(4))
    first = run(b, opt_b, range(2))
    assert all(torch.equal(x, y) for x, y in zip(ref[:2], first, strict=True))
    c = PartialFCHead(DIM, C, nb, sample_rate=0.1, seed=9)
    opt_c = RowAdam(c)
    c.load_state_dict(b.state_dict())
    rest = run(c, opt_c, range(2, 4))
    assert all(torch.equal(x, y) for x, y in zip(ref[2:], rest, strict=True))
    torch.testing.assert_close(c.rows, a.rows)
    other = PartialFCHead(DIM, C, nb, sample_rate=0.1, seed=10)
    assert not torch.equal(
        run(other, RowAdam(other), range(1))[0], ref[0]
    )  # another seed, another sample


def test_reshard_two_three_one_gives_back_the_full_matrix(space) -> None:
    head = PartialFCHead(DIM, C, space.neighbour_table(1), sample_rate=0.3, seed=11)
    opt = RowAdam(head, lr=0.01)
    for s in range(2):
        emb, labels = neighbour_batch(space, seed=s)
        head(emb, labels).backward()
        opt.step()
    full = head.state_dict()
    two = reshard([full], 2)
    assert [(s["class_start"], s["class_stop"]) for s in two] == [
        shard_range(C, 2, r) for r in range(2)
    ]
    three = reshard(two[::-1], 3)  # order of the inputs does not matter
    assert [len(s["rows"]["weight"]) for s in three] == [200, 200, 200]
    back = reshard(three, 1)[0]
    assert set(back["rows"]) == {"weight", "exp_avg", "exp_avg_sq", "step"}
    for key, tensor in full["rows"].items():
        assert torch.equal(back["rows"][key], tensor), key
    fresh = PartialFCHead(DIM, C, space.neighbour_table(1), sample_rate=0.3, seed=0)
    RowAdam(fresh)
    fresh.load_state_dict(back)
    assert torch.equal(fresh.rows, head.rows) and fresh.steps == 2
    with pytest.raises(ValueError, match="reshard"):
        fresh.load_state_dict(three[1])
    with pytest.raises(ValueError, match="RowAdam"):
        PartialFCHead(DIM, C, space.neighbour_table(1)).load_state_dict(back)
    with pytest.raises(ValueError, match="gap or overlap"):
        reshard([three[0], three[2]], 2)


def test_bad_inputs_get_clear_errors(space) -> None:
    nb = space.neighbour_table(1)
    head = PartialFCHead(DIM, C, nb)
    with pytest.raises(ValueError, match="class ids in 0..599"):
        head(torch.randn(2, DIM), torch.tensor([0, -1]))
    with pytest.raises(ValueError, match=r"\(batch, 16\)"):
        head(torch.randn(2, DIM + 1), torch.tensor([0, 1]))
    with pytest.raises(ValueError, match="neighbour_table"):
        PartialFCHead(DIM, C, nb[:10])
    with pytest.raises(ValueError, match="sample_rate"):
        PartialFCHead(DIM, C, nb, sample_rate=0.0)
    RowAdam(head)
    with pytest.raises(ValueError, match="one row optimiser"):
        RowSGD(head)
    assert head.slot_names == [
        "exp_avg",
        "exp_avg_sq",
        "step",
    ]  # the refused optimiser left nothing behind


@pytest.mark.parametrize("kind, eight", [("roads", 0.75), ("area", 0.9)])
def test_grid_layouts_are_exact_dense_and_seeded(kind, eight) -> None:
    a = grid_layout(20_001, maps=3, seed=2, kind=kind)
    assert a.num_classes == 20_001 and a.map_names == ["map-0", "map-1", "map-2"]
    assert np.bincount(a.cells[:, 2]).tolist() == [6667, 6667, 6667]
    full = ((a.neighbour_table(1) >= 0).sum(axis=1) == 8).mean()
    assert full > eight  # most cells have all 8 neighbours, like dense streets / a mapped area
    assert a == grid_layout(20_001, maps=3, seed=2, kind=kind)
    assert a != grid_layout(20_001, maps=3, seed=3, kind=kind)
    with pytest.raises(ValueError, match="num_classes >= maps"):
        grid_layout(2, maps=4)
