"""MTNet on tiny configurations: shapes for any hand, contact gating, the EMA
pathway, runs of windows, inference, and an overfit-one-batch check."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mtnet.losses import LossConfig, mtnet_losses
from mtnet.models.mtnet import MTNet, MTNetOutput, fourier_features
from mtnet.train import forward_runs, run_windows

torch.set_num_threads(1)  # the CPU is shared: keep the tests light

from helpers import H, W, tiny_config, two_sensor_hand  # noqa: E402


@pytest.fixture(scope="module")
def small_hand(robot_hand):
    hand = two_sensor_hand(robot_hand)
    assert hand.n_sensors == 2 and hand.n_taxels == 10 + 15 and hand.n_fingers == 2
    return hand


def _frames(b, k=3, seed=0, h=H, w=W):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (b, k, 3, h, w), dtype=torch.uint8, generator=g)


def _targets(hand, b, seed=0):
    """Forces that a tiny decoder can fit: one force vector on each sample's touched sensor."""
    g = torch.Generator().manual_seed(seed)
    contact = torch.zeros(b, hand.n_sensors)
    for i in range(b):
        contact[i, i % hand.n_sensors] = 1.0
    ts = torch.from_numpy(hand.taxel_sensor)
    v = torch.randn(b, 3, generator=g) * 0.4 + torch.tensor([0.6, 0.0, 0.0])
    return v[:, None, :] * contact[:, ts][..., None], contact


# ----------------------------------------------------------------------------- shapes
@pytest.mark.parametrize("which", ["default", "two_sensor"])
def test_output_shapes_for_any_hand(which, robot_hand, small_hand):
    hand = robot_hand if which == "default" else small_hand
    torch.manual_seed(0)
    cfg = tiny_config()
    model = MTNet(hand, cfg)
    n, s, b = hand.n_taxels, hand.n_sensors, 4
    assert (model.n_taxels, model.n_sensors) == (n, s)
    assert model.taxel_coords.shape == (n, 3) and model.taxel_sensor.shape == (n,)
    assert model.contact_head[-1].out_features == s
    frames = _frames(b)
    forces, contact = _targets(hand, b)

    model.train()
    out = model(frames, forces)
    assert isinstance(out, MTNetOutput)
    assert out.forces_visual.shape == (b, n, 3) and out.forces_tactile.shape == (b, n, 3)
    assert out.contact_visual.shape == (b, s) and out.contact_tactile.shape == (b, s)
    assert out.z_visual.shape == (b, cfg.feature_dim) and out.z_tactile.shape == (b, cfg.feature_dim)
    for g in (out.prior, out.posterior_visual, out.posterior_tactile, out.posterior_momentum):
        assert g.mean.shape == (b, cfg.latent_dim) and g.logvar.shape == (b, cfg.latent_dim)
    assert out.proj_visual.shape == (b, cfg.contrast_dim) and out.proj_tactile.shape == (b, cfg.contrast_dim)
    assert torch.allclose(out.proj_visual.norm(dim=-1), torch.ones(b), atol=1e-5)
    assert torch.allclose(out.proj_tactile.norm(dim=-1), torch.ones(b), atol=1e-5)

    terms = mtnet_losses(out, forces, contact, model.taxel_sensor, LossConfig())
    assert torch.isfinite(terms["total"])
    terms["total"].backward()

    model.eval()
    f, p = model.predict(frames)
    assert f.shape == (b, n, 3) and p.shape == (b, s)
    assert ((p >= 0) & (p <= 1)).all()


def test_visual_pathway_refuses_windows_of_another_length(robot_hand):
    model = MTNet(robot_hand, tiny_config(k=3))
    with pytest.raises(ValueError, match="3 frames"):
        model.visual(_frames(2, k=4))


def test_float_frames_in_unit_range_equal_uint8(robot_hand):
    torch.manual_seed(0)
    model = MTNet(robot_hand, tiny_config()).eval()
    x = _frames(2)[:, 0]
    with torch.no_grad():
        assert torch.allclose(model.encode_frames(x), model.encode_frames(x.float() / 255.0), atol=1e-6)


def test_taxel_coordinates_are_normalised(robot_hand, small_hand):
    for hand in (robot_hand, small_hand):
        model = MTNet(hand, tiny_config())
        c = model.taxel_coords
        assert c.abs().max().item() == pytest.approx(1.0, abs=1e-5)
        # the widest axis spans exactly [-1, 1]
        span = c.max(0).values - c.min(0).values
        assert span.max().item() == pytest.approx(2.0, abs=1e-5)
        assert torch.equal(model.taxel_sensor, torch.from_numpy(hand.taxel_sensor))


# ----------------------------------------------------------------------------- encoder and decoder details
def test_per_stage_block_counts_skip_the_full_resolution_stage(robot_hand):
    """``blocks_per_stage`` per stage: no block at the stem's resolution, and
    the touch maps still come from the stride-8 stage."""
    from mtnet.models.mtnet import MTNetConfig

    torch.manual_seed(0)
    cfg = tiny_config(channels=(4, 8, 8, 8), blocks_per_stage=(0, 1, 1, 1))
    model = MTNet(robot_hand, cfg).eval()
    enc = model.frame_encoder
    assert len(enc.stages) == 3 and enc.map_block == 1 and enc.map_channels == 8
    with torch.no_grad():
        feats, maps = model.encode_frames(_frames(2)[:, 0], touch=True)
    assert maps.shape == (2, robot_hand.n_sensors, -(-H // 8), -(-W // 8))
    assert torch.isfinite(feats).all()
    assert torch.equal(model.touch_evidence(feats), maps.amax(dim=(2, 3)))  # the features end with each map's maximum
    assert MTNetConfig.from_dict(cfg.to_dict()) == cfg  # as a checkpoint stores it (a JSON list)
    assert cfg.to_dict()["blocks_per_stage"] == [0, 1, 1, 1]
    for bad in ((1, 1), (1, 0, 1, 1), (1, 1, -1, 1)):
        with pytest.raises(ValueError, match="blocks_per_stage"):
            MTNet(robot_hand, tiny_config(channels=(4, 8, 8, 8), blocks_per_stage=bad))


def test_touch_map_top_down_path_brings_the_last_stage_into_the_touch_maps(robot_hand):
    """With ``touch_map_top_down`` the touch maps depend on the stride-16 stage
    (its gradient from the maps alone is non-zero); without it they cannot."""
    from mtnet.models.mtnet import MTNetConfig

    frames = _frames(2)[:, 0]
    last_stage_grads = {}
    for on in (False, True):
        torch.manual_seed(0)
        cfg = tiny_config(channels=(4, 8, 8, 8), touch_map_top_down=on)
        model = MTNet(robot_hand, cfg)
        assert (model.frame_encoder.top_down is not None) == on
        feats, maps = model.encode_frames(frames, touch=True)
        assert maps.shape == (2, robot_hand.n_sensors, -(-H // 8), -(-W // 8))
        assert torch.isfinite(feats).all()
        maps.square().sum().backward()
        grad = model.frame_encoder.stages[-1].conv1.weight.grad
        last_stage_grads[on] = 0.0 if grad is None else grad.abs().sum().item()
        assert MTNetConfig.from_dict(cfg.to_dict()) == cfg
    assert last_stage_grads[False] == 0.0
    assert last_stage_grads[True] > 0.0
    assert MTNetConfig.from_dict({}).touch_map_top_down is False  # checkpoints from before the option
    with pytest.raises(ValueError, match="map_top_down"):
        MTNet(robot_hand, tiny_config(channels=(4, 8, 8), touch_map_top_down=True))


def test_touch_maps_at_stride_4_read_the_stride_4_stage(robot_hand):
    """``touch_map_stride`` 4 gives maps of 4-pixel cells, built from the
    stride-8 map and the stride-4 stage's own output (its lateral convolution
    gets a gradient from the maps); the stride-8 maps have no such path."""
    from mtnet.models.mtnet import MTNetConfig

    frames = _frames(2)[:, 0]
    for stride in (8, 4):
        torch.manual_seed(0)
        cfg = tiny_config(channels=(4, 8, 8), touch_map_stride=stride)
        model = MTNet(robot_hand, cfg)
        feats, maps = model.encode_frames(frames, touch=True)
        assert maps.shape == (2, robot_hand.n_sensors, -(-H // stride), -(-W // stride))
        assert torch.isfinite(feats).all()
        # the touch evidence is each map's maximum, at either stride
        assert torch.equal(model.touch_evidence(feats), maps.amax(dim=(2, 3)))
        assert (model.frame_encoder.lateral is not None) == (stride == 4)
        assert MTNetConfig.from_dict(cfg.to_dict()) == cfg
    maps.square().sum().backward()
    assert model.frame_encoder.lateral.weight.grad.abs().sum() > 0
    assert MTNetConfig.from_dict({}).touch_map_stride == 8  # checkpoints from before the option
    with pytest.raises(ValueError, match="map_stride must be 4 or 8"):
        MTNet(robot_hand, tiny_config(channels=(4, 8, 8), touch_map_stride=2))
    with pytest.raises(ValueError, match="map_stride 4 needs a stride-8 stage"):
        MTNet(robot_hand, tiny_config(channels=(4, 8), touch_map_stride=4))


def test_decoder_basis_is_reused_at_inference_and_follows_weight_changes(robot_hand):
    torch.manual_seed(0)
    model = MTNet(robot_hand, tiny_config()).eval()
    dec, coords = model.decoder, model.taxel_coords
    z = torch.randn(2, model.config.latent_dim)

    def fresh():
        from mtnet.models.mtnet import fourier_features

        phi = dec.basis(fourier_features(coords, dec.frequencies))
        return torch.einsum("nr,brc->bnc", phi, dec.coefficients(z).view(-1, dec.rank, 3))

    with torch.no_grad():
        first = dec(z, coords)
        assert dec._phi is not None and torch.equal(dec(z, coords), first)
        cached = dec._phi
        dec(z, coords)
        assert dec._phi is cached  # not recomputed
        # an optimiser step, a weight load: the basis is recomputed
        dec.basis[0].weight.add_(0.5)
        assert torch.allclose(dec(z, coords), fresh(), atol=1e-6) and not torch.allclose(dec(z, coords), first)
        model.load_state_dict(MTNet(robot_hand, tiny_config()).state_dict())
        assert torch.allclose(dec(z, coords), fresh(), atol=1e-6)
    # with gradients (training) the basis is always computed afresh, so it trains
    out = dec(z, coords)
    out.sum().backward()
    assert dec.basis[0].weight.grad is not None and dec.basis[0].weight.grad.abs().sum() > 0


# ----------------------------------------------------------------------------- contact gating
def test_decoded_forces_vanish_where_the_contact_logit_is_very_negative(robot_hand):
    torch.manual_seed(0)
    model = MTNet(robot_hand, tiny_config()).eval()
    off = 3  # this sensor is forced "not in contact"
    with torch.no_grad():
        last = model.contact_head[-1]
        last.weight[off] = 0.0
        last.bias[off] = -1e4
        last.weight[:off] = 0.0
        last.bias[:off] = 5.0  # and these "in contact"
        z = torch.randn(4, model.config.latent_dim)
        forces, logits = model.decode(z)
        raw = model.decoder(z, model.taxel_coords) * model.config.force_scale
    ts = robot_hand.taxel_sensor
    assert (logits[:, off] == -1e4).all()
    assert forces[:, ts == off].abs().max().item() == 0.0
    on = np.isin(ts, np.arange(off))
    assert forces[:, on].abs().max().item() > 0.0
    # a sensor in contact passes the decoder's output through, scaled by sigmoid(5)
    expected = raw[:, on] * torch.sigmoid(torch.tensor(5.0))
    assert torch.allclose(forces[:, on], expected, atol=1e-6)


def test_gating_follows_the_taxels_sensor_in_a_full_pass(small_hand):
    torch.manual_seed(0)
    model = MTNet(small_hand, tiny_config()).eval()
    with torch.no_grad():
        model.contact_head[-1].weight[1] = 0.0
        model.contact_head[-1].bias[1] = -1e4
        out = model(_frames(3))
    ts = small_hand.taxel_sensor
    assert out.forces_visual[:, ts == 1].abs().max().item() == 0.0
    assert out.forces_visual[:, ts == 0].abs().max().item() > 0.0


# ----------------------------------------------------------------------------- tactile pathway
def test_tactile_encoder_on_loaded_taxels_equals_running_every_taxel(robot_hand):
    """The PointNet runs its MLP on the loaded taxels only; the pooled vector,
    the output and every gradient must be those of running all 1,140."""
    torch.manual_seed(0)
    model = MTNet(robot_hand, tiny_config()).double()
    enc, coords = model.tactile_encoder, model.taxel_coords.double()
    with torch.no_grad():  # half the channels negative on every taxel: max pooling's floor matters
        enc.point[-2].bias[::2] = -6.0
    n = robot_hand.n_taxels
    g = torch.Generator().manual_seed(1)
    forces = torch.zeros(4, n, 3, dtype=torch.float64)
    # window 0 carries no load at all; window 1 loads every taxel; window 2 one taxel, lightly
    forces[1] = torch.randn(n, 3, generator=g, dtype=torch.float64)
    forces[2, 17] = torch.tensor([1e-4, 0.0, 0.0])
    # window 3: a touch's worth, 40 taxels
    picked = torch.randperm(n, generator=g)[:40]
    forces[3, picked] = torch.randn(40, 3, generator=g, dtype=torch.float64) * 2
    weight = torch.randn(4, enc.out[-1].out_features, generator=g, dtype=torch.float64)
    results = []
    for run in (enc.forward, enc.forward_every_taxel):
        enc.zero_grad()
        out = run(coords, forces)
        (out * weight).sum().backward()
        results.append((out.detach(), [p.grad.clone() for p in enc.parameters()]))
    (sparse, sparse_grads), (dense, dense_grads) = results
    torch.testing.assert_close(sparse, dense, rtol=1e-12, atol=1e-12)
    for a, b in zip(sparse_grads, dense_grads):
        torch.testing.assert_close(a, b, rtol=1e-10, atol=1e-12)
    assert all(b.abs().max() > 0 for b in dense_grads)
    # the fully loaded window's max pooling has negative channels; the others take the unloaded taxels' 0
    h = enc.point(torch.cat([fourier_features(coords, enc.frequencies), forces[1], forces[1].norm(dim=-1, keepdim=True)], dim=-1))
    assert ((h * torch.tanh(forces[1].norm(dim=-1, keepdim=True) / 0.4)).max(dim=0).values < 0).any()


# ----------------------------------------------------------------------------- momentum pathway
def test_momentum_pathway_starts_as_a_copy_and_takes_no_gradient(small_hand):
    torch.manual_seed(0)
    model = MTNet(small_hand, tiny_config())
    online = list(model.tactile_encoder.parameters()) + list(model.tactile_posterior_head.parameters())
    ema = list(model.momentum_encoder.parameters()) + list(model.momentum_head.parameters())
    assert len(online) == len(ema) > 0
    for p, q in zip(online, ema):
        assert torch.equal(p, q) and p.data_ptr() != q.data_ptr()
        assert not q.requires_grad
    forces, contact = _targets(small_hand, 4)
    model.train()
    out = model(_frames(4), forces)
    assert not out.posterior_momentum.mean.requires_grad
    mtnet_losses(out, forces, contact, model.taxel_sensor, LossConfig())["total"].backward()
    assert all(q.grad is None for q in ema)
    assert all(p.grad is not None for p in online)


def test_ema_update_moves_momentum_weights_towards_the_online_ones(small_hand):
    torch.manual_seed(0)
    m = 0.9
    model = MTNet(small_hand, tiny_config(ema_momentum=m))
    online = list(model.tactile_encoder.parameters()) + list(model.tactile_posterior_head.parameters())
    ema = list(model.momentum_encoder.parameters()) + list(model.momentum_head.parameters())
    # a few optimiser steps move the online weights away
    opt = torch.optim.SGD([p for p in model.parameters() if p.requires_grad], lr=0.5)
    forces, contact = _targets(small_hand, 4)
    model.train()
    for _ in range(2):
        out = model(_frames(4), forces)
        opt.zero_grad()
        mtnet_losses(out, forces, contact, model.taxel_sensor, LossConfig())["total"].backward()
        opt.step()
    assert all(q.grad is None for q in ema)  # and the optimiser left them alone
    before = [q.detach().clone() for q in ema]
    gap_before = sum(float((p.detach() - q).norm()) for p, q in zip(online, before))
    assert gap_before > 0
    model.update_momentum()
    for p, q, q0 in zip(online, ema, before):
        assert torch.allclose(q, m * q0 + (1 - m) * p, atol=1e-7)
    gap_after = sum(float((p.detach() - q).norm()) for p, q in zip(online, ema))
    assert gap_after == pytest.approx(m * gap_before, rel=1e-4)
    # repeated updates converge on the online weights
    for _ in range(300):
        model.update_momentum()
    assert sum(float((p.detach() - q).norm()) for p, q in zip(online, ema)) < 1e-3 * gap_before


def test_momentum_posterior_comes_from_the_momentum_pathway(small_hand):
    torch.manual_seed(0)
    model = MTNet(small_hand, tiny_config()).eval()
    forces, _ = _targets(small_hand, 3)
    frames = _frames(3)
    with torch.no_grad():
        out = model(frames, forces)
        assert torch.allclose(out.posterior_momentum.mean, out.posterior_tactile.mean, atol=1e-6)  # still a copy
        for q in model.momentum_head.parameters():
            q.add_(0.1)
        out2 = model(frames, forces)
    assert torch.allclose(out2.posterior_tactile.mean, out.posterior_tactile.mean)
    assert not torch.allclose(out2.posterior_momentum.mean, out.posterior_momentum.mean)


# ----------------------------------------------------------------------------- runs of windows
def test_run_windows_equals_visual_on_each_window(robot_hand):
    torch.manual_seed(0)
    model = MTNet(robot_hand, tiny_config()).eval()
    k, length, runs = 3, 4, 2
    frames = _frames(runs, k=length + k - 1, seed=5)
    with torch.no_grad():
        z = run_windows(model, frames)
        assert z.shape == (runs * length, model.config.feature_dim)
        expected = torch.cat([model.visual(frames[r, j : j + k][None]) for r in range(runs) for j in range(length)])
    assert torch.allclose(z, expected, atol=1e-5)
    # and the order matters: a shuffled run gives other features
    with torch.no_grad():
        shuffled = run_windows(model, frames[:, torch.tensor([1, 0, 2, 3, 4, 5])])
    assert not torch.allclose(shuffled[:2], z[:2], atol=1e-4)


def test_proximity_head_adds_closeness_features_before_the_touch_evidence(robot_hand):
    """The closeness maxima sit between the encoder's features and the touch
    evidence, which stays last; a loss on the closeness reaches the proximity
    head and not the touch head; a model without the head says so."""
    from mtnet.models.mtnet import MTNetConfig

    torch.manual_seed(0)
    frames = _frames(2)[:, 0]
    plain = MTNet(robot_hand, tiny_config())
    assert plain.proximity_head is None and MTNetConfig.from_dict({}).proximity_head is False
    with pytest.raises(ValueError, match="no proximity head"):
        plain.proximity(plain.encode_frames(frames))
    model = MTNet(robot_hand, tiny_config(proximity_head=True))
    s = robot_hand.n_sensors
    feats, maps = model.encode_frames(frames, touch=True)
    assert feats.shape[1] == plain.encode_frames(frames).shape[1] + s
    assert torch.equal(model.touch_evidence(feats), maps.amax(dim=(2, 3)))
    closeness = model.proximity(feats)
    assert closeness.shape == (2, s)
    closeness.sum().backward()
    touch_grad = model.touch_head.weight.grad
    assert model.proximity_head.weight.grad.abs().sum() > 0 and (touch_grad is None or touch_grad.abs().sum() == 0)
    assert model.visual(_frames(2, k=model.config.k)).shape == (2, model.config.feature_dim)


def test_runs_carry_closeness_to_the_proximity_loss(small_dataset):
    from mtnet.data.windows import WindowDataset
    from mtnet.train import RunSampler

    ds = WindowDataset(small_dataset, split="train", k=3, threads=1, proximity=True)
    torch.manual_seed(0)
    model = MTNet(ds.hand, tiny_config(image_height=ds.height, image_width=ds.width, proximity_head=True))
    batch = RunSampler(ds, 4, contact_fraction=0.5, seed=0).draw(2)
    out, forces, contact = forward_runs(model, batch, unaligned=False)
    assert out.extra["proximity_logits"].shape == out.extra["proximity_target"].shape == (2 * (4 + 3 - 1), ds.n_sensors)
    cfg = LossConfig(weights={**LossConfig().weights, "proximity": 1.0})
    terms = mtnet_losses(out, forces, contact, model.taxel_sensor, cfg)
    assert torch.isfinite(terms["proximity"]) and terms["proximity"] > 0


def test_runs_carry_closeness_for_hard_negatives_without_a_proximity_head(small_dataset):
    from mtnet.data.windows import WindowDataset
    from mtnet.train import RunSampler

    ds = WindowDataset(small_dataset, split="train", k=3, threads=1, proximity=True)
    torch.manual_seed(0)
    model = MTNet(ds.hand, tiny_config(image_height=ds.height, image_width=ds.width))
    batch = RunSampler(ds, 4, contact_fraction=0.5, seed=0).draw(2)
    out, forces, contact = forward_runs(model, batch, unaligned=False)
    assert "proximity_logits" not in out.extra
    assert out.extra["closeness"].shape == (2 * (4 + 3 - 1), ds.n_sensors)
    # each window's closeness is its last frame's
    assert torch.equal(out.extra["window_closeness"], batch["proximity"][:, 2:].flatten(0, 1))
    assert out.extra["window_closeness"].shape == contact.shape
    terms = mtnet_losses(out, forces, contact, model.taxel_sensor, LossConfig(hard_negative_weight=4.0))
    assert torch.isfinite(terms["total"])
    terms["total"].backward()


def test_runs_from_a_real_dataset_match_its_windows(small_dataset):
    from mtnet.data.windows import WindowDataset
    from mtnet.train import RunSampler

    k, length = 3, 4
    ds = WindowDataset(small_dataset, split="train", k=k, threads=1)
    torch.manual_seed(0)
    model = MTNet(ds.hand, tiny_config(image_height=ds.height, image_width=ds.width)).eval()
    starts = ds.run_starts(length)
    assert len(starts) > 0
    start = int(starts[len(starts) // 2])
    run = ds.run(start, length)
    assert run["frames"].shape[0] == length + k - 1
    batch = {key: v[None] for key, v in run.items()}
    with torch.no_grad():
        out, forces, contact = forward_runs(model, batch, unaligned=False)
        windows = [ds[start + j] for j in range(length)]
        expected_z = model.visual(torch.stack([w["frames"] for w in windows]))
    assert torch.allclose(out.z_visual, expected_z, atol=1e-5)
    assert torch.equal(forces, torch.stack([w["forces"] for w in windows]))
    assert torch.equal(contact, torch.stack([w["contact"] for w in windows]).to(contact.dtype))

    sampler = RunSampler(ds, length, contact_fraction=0.5, seed=0)
    b = sampler.draw(2)
    assert b["frames"].shape == (2, length + k - 1, 3, ds.height, ds.width) and b["frames"].dtype == torch.uint8
    assert b["forces"].shape == (2, length, ds.hand.n_taxels, 3)
    assert b["contact"].shape == (2, length, ds.hand.n_sensors)


# ----------------------------------------------------------------------------- inference
def test_inference_uses_the_prior_mean_deterministically(small_hand):
    torch.manual_seed(0)
    model = MTNet(small_hand, tiny_config())
    frames = _frames(3)
    for mode in ("eval", "train"):
        getattr(model, mode)()
        with torch.no_grad():
            a = model(frames)
            b = model(frames)
            f, c = model.decode(a.prior.mean)
        assert a.forces_tactile is None and a.posterior_visual is None and a.posterior_tactile is None
        assert torch.equal(a.forces_visual, b.forces_visual) and torch.equal(a.contact_visual, b.contact_visual)
        assert torch.allclose(a.forces_visual, f, atol=1e-6) and torch.allclose(a.contact_visual, c, atol=1e-6)
    model.eval()
    with torch.no_grad():
        a = model(frames)
        # a sample of the prior gives something else: the mean is really what is used
        other, _ = model.decode(a.prior.sample())
    assert not torch.allclose(other, a.forces_visual)
    f, p = model.predict(frames)
    assert torch.allclose(f, a.forces_visual) and torch.allclose(p, torch.sigmoid(a.contact_visual))


def test_training_pass_samples_and_eval_pass_does_not(small_hand):
    torch.manual_seed(0)
    model = MTNet(small_hand, tiny_config())
    frames = _frames(3)
    forces, _ = _targets(small_hand, 3)
    model.eval()
    with torch.no_grad():
        a, b = model(frames, forces), model(frames, forces)
    assert torch.equal(a.forces_visual, b.forces_visual) and torch.equal(a.forces_tactile, b.forces_tactile)
    f, _ = model.decode(a.posterior_visual.mean)
    assert torch.allclose(a.forces_visual, f, atol=1e-6)
    model.train()
    torch.manual_seed(1)
    with torch.no_grad():
        c = model(frames, forces)
        d = model(frames, forces)
    assert not torch.allclose(c.forces_tactile, d.forces_tactile)


@pytest.mark.parametrize("unaligned", [False, True])
def test_training_pass_decodes_the_means_when_decode_samples_is_off(small_hand, unaligned):
    from dataclasses import replace

    torch.manual_seed(0)
    model = MTNet(small_hand, replace(tiny_config(), decode_samples=False)).train()
    frames = _frames(3)
    forces, _ = _targets(small_hand, 3)
    with torch.no_grad():
        a, b = model(frames, forces, unaligned=unaligned), model(frames, forces, unaligned=unaligned)
        assert torch.equal(a.forces_visual, b.forces_visual) and torch.equal(a.forces_tactile, b.forces_tactile)
        visual = a.prior if unaligned else a.posterior_visual
        assert torch.allclose(a.forces_visual, model.decode(visual.mean)[0], atol=1e-6)
        assert torch.allclose(a.forces_tactile, model.decode(a.posterior_tactile.mean)[0], atol=1e-6)


# ----------------------------------------------------------------------------- learning
@pytest.mark.timeout(120)
@pytest.mark.parametrize("ablate", ["none", "unaligned"])
def test_overfit_one_batch(small_hand, ablate):
    """~150 Adam steps on one fixed batch must drive the visual reconstruction
    loss far down; with ``unaligned`` the visual path has only the frames, so
    this also checks inference (the prior mean) learnt it."""
    torch.manual_seed(0)
    model = MTNet(small_hand, tiny_config())
    b = 8
    frames = _frames(b, seed=1)
    forces, contact = _targets(small_hand, b, seed=1)
    cfg = LossConfig(ablate=ablate)
    unaligned = ablate == "unaligned"
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    history = []
    model.train()
    for _ in range(150):
        out = model(frames, forces, unaligned=unaligned)
        terms = mtnet_losses(out, forces, contact, model.taxel_sensor, cfg)
        opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        opt.step()
        model.update_momentum()
        history.append(float(terms["wmse_visual"].detach()))
    start, end = history[0], float(np.mean(history[-10:]))
    assert end < 0.2 * start, f"wmse_visual {start:.4f} -> {end:.4f}"
    if unaligned:
        model.eval()
        pred, _ = model.predict(frames)
        inference = mtnet_losses(
            MTNetOutput(pred, out.contact_visual, out.forces_tactile, out.contact_tactile, out.z_visual, out.z_tactile, out.prior, None, None, None),
            forces, contact, model.taxel_sensor, LossConfig(ablate="unaligned"),
        )["wmse_visual"]  # fmt: skip
        assert float(inference) < 0.2 * start
