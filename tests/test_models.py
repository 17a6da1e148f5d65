"""PointNet++ encoder, heads and place model: sizes, exactness of the fast paths, determinism."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from pydantic import ValidationError

from placecell.config import ModelConfig, SetAbstractionConfig
from placecell.models import LinearHead, NormalizedHead, build_model, count_parameters, sampling
from placecell.models.pointnet2 import PointNet2Encoder
from placecell.models.sampling import ball_query, farthest_point_sample, index_points

torch.set_num_threads(1)

# The paper's appendix: parameters of the whole model at each embedding size, 17,061 classes
# ("4192" in the paper's table is 4096: its count is what 4096 gives).
PAPER_PARAMS = {16: 1.8e6, 512: 10.3e6, 1024: 19.2e6, 2048: 36.9e6, 4096: 72.4e6}


def scans(
    b: int = 3, n: int = 300, seed: int = 0, dtype: torch.dtype = torch.float32
) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    pts = torch.randn(b, n, 5, generator=g, dtype=dtype) * 8
    pts[..., 2] = pts[..., 2].abs() / 4 - 1.8  # a flat-ish scene
    pts[..., 3] = torch.rand(b, n, generator=g, dtype=dtype) * 255
    return pts


def tiny_cfg(**kw) -> ModelConfig:
    levels = [
        SetAbstractionConfig(centroids=32, radius=6.0, neighbours=8, widths=[16, 16, 32]),
        SetAbstractionConfig(centroids=8, radius=15.0, neighbours=8, widths=[32, 48]),
        SetAbstractionConfig(centroids=None, radius=70.0, widths=[64]),
    ]
    return ModelConfig(preset="lite", levels=levels, fc_widths=[32], embedding_dim=24, **kw)


# ---------------------------------------------------------------------------- sizes
@pytest.mark.parametrize("dim", sorted(PAPER_PARAMS))
def test_paper_preset_matches_the_papers_parameter_counts(dim: int) -> None:
    with torch.device("meta"):
        model = build_model(ModelConfig(embedding_dim=dim), 17061)
    n = count_parameters(model)
    assert abs(n - PAPER_PARAMS[dim]) / PAPER_PARAMS[dim] < 0.03, n


def test_paper_model_is_within_ten_percent_of_10_3m_and_decoder_is_512_by_17061() -> None:
    with torch.device("meta"):
        model = build_model(ModelConfig(), 17061)
    assert abs(count_parameters(model) - 10.3e6) / 10.3e6 < 0.10
    assert count_parameters(model.head) == 512 * 17061 + 17061
    assert model.embedding_dim == 512


def test_lite_preset_is_smaller_and_256_d() -> None:
    with torch.device("meta"):
        lite = build_model(ModelConfig(preset="lite"), 17061)
        paper = build_model(ModelConfig(), 17061)
    assert lite.embedding_dim == 256
    assert count_parameters(lite.encoder) < count_parameters(paper.encoder) / 3


def test_intensity_adds_one_input_channel_to_the_first_layer() -> None:
    with torch.device("meta"):
        a = build_model(ModelConfig(preset="lite"), 10)
        b = build_model(ModelConfig(preset="lite", use_intensity=True), 10)
    first = b.encoder.levels[0].first
    assert first.in_features == 4
    assert count_parameters(b) - count_parameters(a) == first.out_features


# ---------------------------------------------------------------------------- config
def test_config_rejects_unknown_fields_and_bad_levels() -> None:
    with pytest.raises(ValidationError):
        ModelConfig(embeding_dim=3)  # typo
    with pytest.raises(ValidationError, match="group all"):
        ModelConfig(
            levels=[SetAbstractionConfig(centroids=8, radius=1.0, neighbours=4, widths=[8])]
        )
    with pytest.raises(ValidationError, match="together"):
        SetAbstractionConfig(centroids=8, radius=1.0, widths=[8])


def test_resolved_fills_only_what_was_left_to_the_preset() -> None:
    cfg = ModelConfig(preset="lite", embedding_dim=64)
    assert cfg.levels is None
    r = cfg.resolved()
    assert (
        r.embedding_dim == 64
        and r.fc_widths == [256]
        and r.levels is not None
        and len(r.levels) == 3
    )
    assert ModelConfig().resolved().embedding_dim == 512


# ---------------------------------------------------------------------------- sampling
def fps_reference(x: np.ndarray, count: int) -> list[int]:
    chosen, dist = [0], np.full(len(x), np.inf)
    for _ in range(count - 1):
        dist = np.minimum(dist, ((x - x[chosen[-1]]) ** 2).sum(1))
        chosen.append(int(dist.argmax()))
    return chosen


def test_farthest_point_sample_matches_the_textbook_loop_and_restores_threads() -> None:
    torch.set_num_threads(2)
    try:
        xyz = torch.randn(2, 200, 3, dtype=torch.float64) * 20
        idx = farthest_point_sample(xyz, 40)
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(1)
    for b in range(2):
        assert idx[b].tolist() == fps_reference(xyz[b].numpy(), 40)
    assert len(set(idx[0].tolist())) == 40


@pytest.mark.parametrize("counts", [[256, 64], [16]])
def test_numpy_fps_chain_picks_the_tensor_versions_indices(counts: list[int]) -> None:
    """The exported graph's pre-step must pick the very centroids the checkpoint picks: every
    level, float32, on scans of street scale, and with more centroids than points (repeats)."""
    rng = np.random.default_rng(5)
    for n in (1638, 700, 300):
        xyz = torch.from_numpy(rng.normal(0, 25, (3, n, 3)).astype(np.float32))
        got = sampling.farthest_point_chain(xyz.numpy(), counts)
        level_xyz = xyz
        for idx, count in zip(got, counts):
            want = farthest_point_sample(level_xyz, count)
            assert idx.dtype == np.int64 and np.array_equal(idx, want.numpy())
            level_xyz = index_points(level_xyz, want)
    # more centroids than points: every point once, then repeats of chosen ones (which one
    # repeats is decided by rounding residues of zero, so it may differ from torch's)
    few = sampling.farthest_point_chain(rng.normal(0, 25, (1, 10, 3)), [16])[0][0]
    assert sorted(set(few[:10].tolist())) == list(range(10)) and set(few[10:]) <= set(few[:10])


def test_encoder_with_given_centroids_equals_sampling_inside() -> None:
    enc = PointNet2Encoder(ModelConfig(preset="lite").resolved()).eval()
    points = torch.randn(2, 900, 5) * 10
    given = sampling.farthest_point_chain(points[..., :3].numpy(), enc.centroid_counts)
    with torch.no_grad():
        inside = enc(points)
        outside = enc(points, [torch.from_numpy(c) for c in given])
    assert torch.equal(inside, outside)


def test_ball_query_matches_brute_force_in_any_block_size(monkeypatch: pytest.MonkeyPatch) -> None:
    xyz = torch.randn(2, 150, 3) * 5
    centres = index_points(xyz, farthest_point_sample(xyz, 20))
    monkeypatch.setattr(sampling, "MAX_BLOCK", 150 * 2 * 3)  # three centres per block
    got = ball_query(xyz, centres, radius=3.0, k=6)
    for b in range(2):
        for s in range(20):
            d = ((xyz[b] - centres[b, s]) ** 2).sum(-1)
            inside = torch.nonzero(d <= 9.0).flatten().tolist()[:6]
            want = inside + [inside[0]] * (6 - len(inside))
            assert got[b, s].tolist() == want


def test_ball_query_asking_for_more_neighbours_than_points_pads() -> None:
    xyz = torch.randn(1, 5, 3)
    out = ball_query(xyz, xyz[:, :2], radius=100.0, k=8)
    assert out.shape == (1, 2, 8)
    assert out[0, 0].tolist() == [0, 1, 2, 3, 4, 0, 0, 0]


# ---------------------------------------------------------------------------- exactness
def textbook_encoder(enc: torch.nn.Module, points: torch.Tensor) -> torch.Tensor:
    """PointNet++ as written in the paper: concat, MLP with BN-ReLU per row, then max-pool."""
    xyz, feats = enc.split_input(points)
    for level in enc.levels:
        cfg, b = level.cfg, xyz.shape[0]
        if cfg.group_all:
            rel, f, centres = (
                xyz.unsqueeze(1) / cfg.radius,
                feats.unsqueeze(1),
                xyz.new_zeros(b, 1, 3),
            )
        else:
            centres = index_points(xyz, farthest_point_sample(xyz, cfg.centroids))
            nidx = ball_query(xyz, centres, cfg.radius, cfg.neighbours)
            rel = (index_points(xyz, nidx) - centres.unsqueeze(2)) / cfg.radius
            f = index_points(feats, nidx) if feats is not None else None
        x = torch.cat([rel, f], -1) if f is not None else rel
        s, k = x.shape[1:3]
        rows = x.reshape(b * s * k, -1)
        for lin, bn in zip([level.first, *level.layers], level.norms):
            rows = F.relu(bn(lin(rows)))
        xyz, feats = centres, rows.view(b, s, k, -1).amax(2)
    return enc.embedding(enc.fc(feats.squeeze(1)))


@pytest.mark.parametrize("use_intensity", [False, True])
def test_fast_encoder_equals_the_textbook_in_value_gradient_and_bn_state(
    use_intensity: bool,
) -> None:
    cfg = tiny_cfg(use_intensity=use_intensity, dropout=0.0)
    fast, ref = (build_model(cfg, 7, seed=3).double() for _ in range(2))
    with torch.no_grad():  # negative BN scales exercise the sign trick of the fused pooling
        for m in (fast, ref):
            for level in m.encoder.levels:
                w = level.norms[-1].weight
                w.copy_(torch.linspace(-1.5, 1.5, w.numel(), dtype=torch.float64))
    pts = scans(dtype=torch.float64)
    e_fast, e_ref = fast.encoder(pts), textbook_encoder(ref.encoder, pts)
    assert torch.allclose(e_fast, e_ref, atol=1e-10, rtol=1e-9)
    e_fast.square().sum().backward()
    e_ref.square().sum().backward()
    for (name, p), q in zip(fast.encoder.named_parameters(), ref.encoder.parameters()):
        scale = q.grad.abs().max().item() + 1e-6  # biases before a BN have ~0 gradient
        assert (p.grad - q.grad).abs().max().item() <= 1e-8 * scale + 1e-12, name
    for a, b in zip(fast.encoder.buffers(), ref.encoder.buffers()):
        assert torch.allclose(a.double(), b.double(), atol=1e-12)
    fast.eval(), ref.eval()
    with torch.no_grad():
        assert torch.allclose(fast.encoder(pts), textbook_encoder(ref.encoder, pts), atol=1e-10)


def test_single_layer_levels_work_with_the_fused_pooling() -> None:
    levels = [
        SetAbstractionConfig(centroids=16, radius=6.0, neighbours=4, widths=[8]),
        SetAbstractionConfig(centroids=None, radius=70.0, widths=[16]),
    ]
    cfg = ModelConfig(levels=levels, fc_widths=[], embedding_dim=4, dropout=0.0)
    fast, ref = (build_model(cfg, 3, seed=0).double() for _ in range(2))
    pts = scans(dtype=torch.float64)
    assert torch.allclose(fast.encoder(pts), textbook_encoder(ref.encoder, pts), atol=1e-10)


# ---------------------------------------------------------------------------- model
def test_embed_is_unit_length_and_forward_gives_logits_for_every_class() -> None:
    model = build_model(tiny_cfg(), num_classes=11, seed=0)
    emb, logits = model(scans())
    assert emb.shape == (3, 24) and logits.shape == (3, 11)
    assert torch.allclose(emb.norm(dim=1), torch.ones(3), atol=1e-5)
    raw = build_model(tiny_cfg(normalize=False), num_classes=11, seed=0).embed(scans())
    assert not torch.allclose(raw.norm(dim=1), torch.ones(3), atol=1e-3)


def test_heads_follow_the_config() -> None:
    assert isinstance(build_model(tiny_cfg(), 5).head, LinearHead)
    head = build_model(tiny_cfg(head="arcface"), 5).head
    assert isinstance(head, NormalizedHead)
    z = head(torch.randn(4, 24) * 10)
    assert z.abs().max() <= 1 + 1e-6


def test_same_seed_same_weights_and_training_step_and_global_rng_untouched() -> None:
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a, b = build_model(tiny_cfg(), 9, seed=5), build_model(tiny_cfg(), 9, seed=5)
    assert torch.equal(torch.rand(1), before)
    for p, q in zip(a.state_dict().values(), b.state_dict().values()):
        assert torch.equal(p, q)
    y = torch.tensor([1, 4, 7])
    grads = []
    for m in (a, b):
        torch.manual_seed(0)  # dropout
        F.cross_entropy(m(scans())[1], y).backward()
        grads.append(torch.cat([p.grad.flatten() for p in m.parameters()]))
    assert torch.equal(grads[0], grads[1])


def test_eval_embedding_of_a_scan_does_not_depend_on_its_batch() -> None:
    model = build_model(tiny_cfg(), 5, seed=0)
    model(scans(b=4, seed=1))  # one training step's worth of BN statistics
    model.eval()
    with torch.inference_mode():
        batch = scans(b=4, seed=2)
        together = model.embed(batch)
        alone = torch.cat([model.embed(batch[i : i + 1]) for i in range(4)])
    assert torch.allclose(together, alone, atol=1e-5)


def test_bf16_autocast_stays_close_to_fp32() -> None:
    model = build_model(tiny_cfg(), 5, seed=0)
    model(scans(b=4, seed=1))
    model.eval()
    pts = scans(b=4, seed=2) + torch.tensor([60.0, -40.0, 0.0, 0.0, 0.0])  # far from the origin
    with torch.inference_mode():
        ref = model.embed(pts)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = model.embed(pts).float()
    assert (ref * low).sum(1).min() > 0.98


def test_bad_input_is_refused_with_a_clear_message() -> None:
    model = build_model(tiny_cfg(use_intensity=True), 5)
    with pytest.raises(ValueError, match="batch, num_points"):
        model(torch.zeros(10, 3))
    with pytest.raises(ValueError, match="intensity"):
        model(torch.zeros(2, 50, 3))
    with pytest.raises(ValueError, match="num_classes"):
        build_model(tiny_cfg(), 0)


def test_a_frozen_encoder_input_still_trains_the_pooling_scale() -> None:
    from placecell.models.pooling import bn_relu_max, bn_sign

    bn = torch.nn.BatchNorm1d(4)
    z = torch.randn(6, 5, 4)  # no gradient wanted for z itself
    bn_relu_max(z, bn, bn_sign(bn)).sum().backward()
    assert bn.weight.grad is not None and bn.bias.grad is not None


# ---------------------------------------------------------------------------- neck
def test_the_neck_standardises_each_embedding_channel_and_is_fixed_in_eval() -> None:
    model = build_model(tiny_cfg(neck="batchnorm", normalize=False, dropout=0.0), 5, seed=0)
    plain = build_model(tiny_cfg(normalize=False, dropout=0.0), 5, seed=0)
    pts = scans(b=6)
    model.train()
    raw = plain.train().embed(pts)  # the same weights without the neck
    emb = model.embed(pts)
    assert torch.allclose(emb.mean(0), torch.zeros(emb.shape[1]), atol=1e-5)
    assert torch.allclose(emb.var(0, unbiased=False), torch.ones(emb.shape[1]), atol=1e-3)
    assert torch.allclose((raw - raw.mean(0)) / raw.std(0, unbiased=False), emb, atol=1e-3)
    neck = model.neck
    model.eval(), plain.eval()
    with torch.no_grad():
        want = (plain.embed(pts) - neck.running_mean) / torch.sqrt(neck.running_var + neck.eps)
        assert torch.allclose(model.embed(pts), want, atol=1e-5)
        assert torch.allclose(model.embed(pts[:1]), want[:1], atol=1e-5)  # one scan at a time


def test_frozen_batchnorm_leaves_the_neck_tracking_the_batches() -> None:
    from placecell.training.optim import freeze_batchnorm

    model = build_model(tiny_cfg(neck="batchnorm"), 5, seed=0).train()
    freeze_batchnorm(model)
    norms = [m for m in model.encoder.modules() if isinstance(m, torch.nn.BatchNorm1d)]
    assert norms and not any(m.training for m in norms)
    assert model.neck.training
    before = model.neck.running_mean.clone()
    model(scans(b=4))
    assert not torch.equal(before, model.neck.running_mean)
