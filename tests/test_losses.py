"""Masked cross-entropy: what is masked, what is not, margins, and finite values everywhere."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from placecell.config import LossConfig
from placecell.losses import MaskedCrossEntropy, build_loss, mask_neighbours
from placecell.places.labels import ClassSpace

NB = torch.tensor([[1, 2, -1], [0, -1, -1], [0, 3, -1], [2, -1, -1], [-1, -1, -1]])  # 5 classes


def logits_and_targets(
    seed: int = 0, classes: int = 5, batch: int = 6
) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    z = torch.randn(batch, classes, generator=g) * 3
    t = torch.randint(0, classes, (batch,), generator=g)
    return z.requires_grad_(), t


def test_gradient_is_exactly_zero_on_masked_logits_and_nonzero_elsewhere() -> None:
    z, t = logits_and_targets()
    MaskedCrossEntropy(NB)(z, t).backward()
    for i, target in enumerate(t.tolist()):
        masked = {c for c in NB[target].tolist() if c >= 0 and c != target}
        for c in range(5):
            if c in masked:
                assert z.grad[i, c].item() == 0.0
            else:
                assert z.grad[i, c].item() != 0.0


def test_loss_equals_cross_entropy_over_the_unmasked_classes() -> None:
    z, t = logits_and_targets(seed=1)
    got = MaskedCrossEntropy(NB)(z, t)
    want = []
    for i, target in enumerate(t.tolist()):
        keep = [c for c in range(5) if c == target or c not in NB[target].tolist()]
        want.append(-torch.log_softmax(z[i, keep], 0)[keep.index(target)])
    assert torch.allclose(got, torch.stack(want).mean())


@pytest.mark.parametrize("table", [torch.empty(5, 0, dtype=torch.long), torch.full((5, 4), -1)])
def test_radius_zero_is_plain_cross_entropy(table: torch.Tensor) -> None:
    z, t = logits_and_targets(seed=2)
    assert torch.allclose(MaskedCrossEntropy(table)(z, t), F.cross_entropy(z, t))


def test_the_target_is_never_masked_even_when_listed_as_its_own_neighbour() -> None:
    table = torch.tensor([[0, 1], [0, 1]])  # each row lists itself
    z = torch.tensor([[1.0, 2.0], [3.0, -1.0]], requires_grad=True)
    t = torch.tensor([0, 1])
    masked = mask_neighbours(z, t, table)
    assert masked[0, 0] == 1.0 and masked[1, 1] == -1.0
    assert torch.isinf(masked[0, 1]) and torch.isinf(masked[1, 0])
    loss = MaskedCrossEntropy(table)(z, t)
    assert loss.item() == pytest.approx(0.0, abs=1e-7)  # only the target is left in each row


def test_class_zero_as_a_neighbour_is_masked_despite_padding_writing_to_column_zero() -> None:
    table = torch.tensor([[-1, -1], [-1, 0]])  # class 1's neighbour is class 0, after padding
    masked = mask_neighbours(torch.zeros(1, 2), torch.tensor([1]), table)
    assert torch.isinf(masked[0, 0]) and masked[0, 1] == 0.0


def test_cosface_reduces_to_its_formula() -> None:
    cos = torch.tensor([[0.5, 0.2, -0.1, 0.9, 0.0]])
    t = torch.tensor([0])
    loss = MaskedCrossEntropy(NB, margin="cosface", scale=2.0, m=0.3)(cos, t)
    # class 0 masks classes 1 and 2; z = s * [cos_t - m, cos_3, cos_4]
    z = [2 * (0.5 - 0.3), 2 * 0.9, 2 * 0.0]
    want = -(z[0] - math.log(sum(math.exp(v) for v in z)))
    assert loss.item() == pytest.approx(want, rel=1e-6)


def test_arcface_reduces_to_its_formula_on_both_sides_of_pi() -> None:
    table = torch.full((3, 1), -1)
    m, s = 0.5, 3.0
    cos = torch.tensor([[0.6, 0.1, -0.3], [-0.2, -0.95, 0.4]])
    t = torch.tensor([0, 1])
    loss = MaskedCrossEntropy(table, margin="arcface", scale=s, m=m)(cos, t)
    target_0 = math.cos(math.acos(0.6) + m)  # θ + m < π
    assert math.acos(-0.95) + m > math.pi
    target_1 = -0.95 - m * math.sin(m)  # past π: the monotone continuation
    rows = [[target_0, 0.1, -0.3], [-0.2, target_1, 0.4]]
    want = (
        sum(-(s * r[i] - math.log(sum(math.exp(s * v) for v in r))) for i, r in zip([0, 1], rows))
        / 2
    )
    assert loss.item() == pytest.approx(want, rel=1e-5)


@pytest.mark.parametrize("margin", ["cosface", "arcface"])
def test_margins_stay_finite_at_the_edges(margin: str) -> None:
    cos = torch.tensor(
        [[1.0, -1.0, 0.3, 1.0, -1.0], [-1.0, 1.0, 1.0, 0.0, 0.2]], requires_grad=True
    )
    t = torch.tensor([0, 2])  # target cosines exactly +1 and +1, others at the extremes
    loss = MaskedCrossEntropy(NB, margin=margin)(cos, t)
    loss.backward()
    assert torch.isfinite(loss) and torch.isfinite(cos.grad).all()
    cos2 = torch.tensor([[-1.0, 1.0, 1.0, 1.0, 1.0]], requires_grad=True)
    MaskedCrossEntropy(NB, margin=margin)(cos2, torch.tensor([0])).backward()  # target at -1
    assert torch.isfinite(cos2.grad).all()


def test_margin_only_lowers_the_target_logit() -> None:
    cos = torch.tensor([[0.5, 0.2, -0.1, 0.9, 0.0]])
    loss = MaskedCrossEntropy(torch.full((5, 1), -1), margin="cosface", scale=10.0, m=0.2)
    z = loss.logits(cos, torch.tensor([3]))
    assert torch.allclose(z[0, [0, 1, 2, 4]], 10 * cos[0, [0, 1, 2, 4]])
    assert z[0, 3].item() == pytest.approx(10 * (0.9 - 0.2))


def test_works_with_the_class_space_neighbour_table() -> None:
    cells = np.array(
        [[0, 0, 0], [0, 0, 1], [0, 1, 0], [1, 1, 0], [5, 5, 0]]
    )  # φ order; row 1: map b
    space = ClassSpace(1.0, ["a", "b"], cells)
    loss = MaskedCrossEntropy(space.neighbour_table(1))
    z = torch.zeros(1, 5, requires_grad=True)
    loss(z, torch.tensor([0])).backward()
    # class 0's 1-cell neighbours on map a are classes 2 and 3; class 1 is on map b, class 4 far
    assert z.grad[0, 2] == 0 and z.grad[0, 3] == 0
    assert z.grad[0, 1] != 0 and z.grad[0, 4] != 0


def test_build_loss_follows_the_head_and_config() -> None:
    assert build_loss(LossConfig(), "linear", NB).margin == "none"
    arc = build_loss(LossConfig(scale=30.0), "arcface", NB)
    assert arc.margin == "arcface" and arc.scale == 30.0 and arc.m == 0.5
    assert build_loss(LossConfig(margin=0.25), "cosface", NB).m == 0.25


def test_bad_tables_and_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="neighbour_table"):
        MaskedCrossEntropy(torch.zeros(5))
    with pytest.raises(ValueError, match="neighbour ids"):
        MaskedCrossEntropy(torch.tensor([[5], [0]]))
    with pytest.raises(ValueError, match="margin"):
        MaskedCrossEntropy(NB, margin="sphereface")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"\(batch, 5\)"):
        MaskedCrossEntropy(NB)(torch.zeros(2, 4), torch.tensor([0, 1]))
