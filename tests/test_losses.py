"""The eleven MTNet losses on small hand-made cases (expected values computed here)."""

from __future__ import annotations

import math

import pytest
import torch
import torch.nn.functional as F

from mtnet import losses as L
from mtnet.losses import LossConfig, mtnet_losses
from mtnet.models.mtnet import Gaussian, MTNetOutput

torch.set_num_threads(1)  # the CPU is shared: keep the tests light

RECONSTRUCTION = {"wmse_visual", "wmae_visual", "wmse_tactile", "wmae_tactile", "bce_contact"}
DISTRIBUTION = {"kl_visual", "kl_tactile", "kl_momentum_prior", "kl_momentum_posterior"}
ALL_LOSSES = RECONSTRUCTION | DISTRIBUTION | {"infonce", "relational"}


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# ----------------------------------------------------------------------------- KL
def test_kl_gaussians_matches_closed_form_2d():
    # q = N((0, 1), diag(1^2, 2^2)), p = N((1, 0), diag(2^2, 1^2))
    # dim 1: ln(2/1) + (1 + 1) / (2 * 4) - 1/2 = ln 2 - 1/4
    # dim 2: ln(1/2) + (4 + 1) / (2 * 1) - 1/2 = -ln 2 + 2
    mean_q, sd_q = torch.tensor([[0.0, 1.0]]), torch.tensor([[1.0, 2.0]])
    mean_p, sd_p = torch.tensor([[1.0, 0.0]]), torch.tensor([[2.0, 1.0]])
    kl = L.kl_gaussians(mean_q, 2 * sd_q.log(), mean_p, 2 * sd_p.log())
    assert kl.shape == ()
    assert kl.item() == pytest.approx(1.75, abs=1e-6)


def test_kl_gaussians_is_batch_mean_of_per_sample_sums():
    # sample 1: the case above (1.75); sample 2: q = p = N(0, I) (0) -> mean 0.875
    mean_q = torch.tensor([[0.0, 1.0], [0.0, 0.0]])
    logvar_q = torch.tensor([[0.0, 2 * math.log(2)], [0.0, 0.0]])
    mean_p = torch.tensor([[1.0, 0.0], [0.0, 0.0]])
    logvar_p = torch.tensor([[2 * math.log(2), 0.0], [0.0, 0.0]])
    assert L.kl_gaussians(mean_q, logvar_q, mean_p, logvar_p).item() == pytest.approx(0.875, abs=1e-6)


def test_kl_of_a_distribution_with_itself_is_zero_and_kl_is_nonnegative():
    g = _gen(0)
    m1, lv1 = torch.randn(16, 6, generator=g), torch.randn(16, 6, generator=g)
    m2, lv2 = torch.randn(16, 6, generator=g) * 3, torch.randn(16, 6, generator=g) * 2
    assert L.kl_gaussians(m1, lv1, m1, lv1).item() == pytest.approx(0.0, abs=1e-6)
    for i in range(16):  # every single pair, not just the mean
        assert L.kl_gaussians(m1[i : i + 1], lv1[i : i + 1], m2[i : i + 1], lv2[i : i + 1]).item() >= 0.0


def test_kl_gaussians_agrees_with_torch_distributions():
    g = _gen(1)
    m1, lv1 = torch.randn(8, 5, generator=g, dtype=torch.float64), torch.randn(8, 5, generator=g, dtype=torch.float64)
    m2, lv2 = torch.randn(8, 5, generator=g, dtype=torch.float64), torch.randn(8, 5, generator=g, dtype=torch.float64)
    q = torch.distributions.Normal(m1, (0.5 * lv1).exp())
    p = torch.distributions.Normal(m2, (0.5 * lv2).exp())
    expected = torch.distributions.kl_divergence(q, p).sum(-1).mean()
    assert torch.allclose(L.kl_gaussians(m1, lv1, m2, lv2), expected, atol=1e-10)


def test_kl_standard_normal_hand_case():
    # mean (1, -1), variances (1, 4):
    # dim 1: 0.5 * (1 + 1 - 1 - 0) = 0.5 ; dim 2: 0.5 * (4 + 1 - 1 - ln 4) = 2 - ln 2
    kl = L.kl_standard_normal(torch.tensor([[1.0, -1.0]]), torch.tensor([[0.0, math.log(4.0)]]))
    assert kl.item() == pytest.approx(2.5 - math.log(2.0), abs=1e-6)
    assert L.kl_standard_normal(torch.zeros(3, 4), torch.zeros(3, 4)).item() == pytest.approx(0.0, abs=1e-7)


# ----------------------------------------------------------------------------- reconstruction
# Toy somatotopic map: taxels 0, 1 on sensor 0, taxel 2 on sensor 1.
TOY_SENSOR = torch.tensor([0, 0, 1])


def test_taxel_weights_on_two_sensor_map():
    contact = torch.tensor([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0], [1.0, 1.0]])
    w = L.taxel_weights(contact, TOY_SENSOR, 10.0)
    assert w.tolist() == [[10.0, 10.0, 1.0], [1.0, 1.0, 10.0], [1.0, 1.0, 1.0], [10.0, 10.0, 10.0]]
    # bool contact states work the same
    assert torch.equal(L.taxel_weights(contact.bool(), TOY_SENSOR, 10.0), w)


def _toy_errors():
    target = torch.zeros(2, 3, 3)
    pred = torch.zeros(2, 3, 3)
    # sample 0: errors (1,0,0), (0,2,0), (1,1,1)  -> squared 1, 4, 3 ; abs 1, 2, 3
    pred[0, 0] = torch.tensor([1.0, 0.0, 0.0])
    pred[0, 1] = torch.tensor([0.0, 2.0, 0.0])
    pred[0, 2] = torch.tensor([1.0, 1.0, 1.0])
    # sample 1: only taxel 2 wrong by (0, 0, -2) -> squared 4, abs 2
    pred[1, 2] = torch.tensor([0.0, 0.0, -2.0])
    target = target + 0.25  # an offset common to both: errors unchanged
    pred = pred + 0.25
    contact = torch.tensor([[1.0, 0.0], [0.0, 1.0]])  # weights [10, 10, 1] and [1, 1, 10]
    return pred, target, contact


def test_weighted_mse_and_mae_hand_case():
    pred, target, contact = _toy_errors()
    w = L.taxel_weights(contact, TOY_SENSOR, 10.0)
    # sum w |e|^2 = 10*1 + 10*4 + 1*3 + 10*4 = 93 ; sum w = 21 + 12 = 33
    assert L.weighted_mse(pred, target, w).item() == pytest.approx(93 / (3 * 33), rel=1e-6)
    # sum w |e|_1 = 10*1 + 10*2 + 1*3 + 10*2 = 53
    assert L.weighted_mae(pred, target, w).item() == pytest.approx(53 / (3 * 33), rel=1e-6)
    # uniform weights: the plain means
    ones = torch.ones(2, 3)
    assert L.weighted_mse(pred, target, ones).item() == pytest.approx(F.mse_loss(pred, target).item(), rel=1e-6)
    assert L.weighted_mae(pred, target, ones).item() == pytest.approx(F.l1_loss(pred, target).item(), rel=1e-6)


def test_contact_bce_equals_the_formula():
    g = _gen(2)
    logits = torch.randn(6, 4, generator=g) * 3
    y = (torch.rand(6, 4, generator=g) > 0.5).float()
    x, t = logits.double(), y.double()
    p = 1 / (1 + torch.exp(-x))
    expected = -(t * torch.log(p) + (1 - t) * torch.log(1 - p)).mean()
    assert L.contact_bce(logits, y).item() == pytest.approx(expected.item(), rel=1e-5)
    assert L.contact_bce(logits, y.bool()).item() == pytest.approx(expected.item(), rel=1e-5)
    # confident and right -> ~0 ; confident and wrong -> ~|logit|
    assert L.contact_bce(torch.tensor([[20.0, -20.0]]), torch.tensor([[1.0, 0.0]])).item() < 1e-6
    assert L.contact_bce(torch.tensor([[20.0, -20.0]]), torch.tensor([[0.0, 1.0]])).item() == pytest.approx(20.0, rel=1e-4)


# ----------------------------------------------------------------------------- representational
def test_infonce_with_identity_targets_is_symmetric_cross_entropy():
    g = _gen(3)
    zv = F.normalize(torch.randn(7, 5, generator=g), dim=-1)
    zt = F.normalize(torch.randn(7, 5, generator=g), dim=-1)
    tau = 0.2
    logits = zv @ zt.T / tau
    idx = torch.arange(7)
    expected = 0.5 * (F.cross_entropy(logits, idx) + F.cross_entropy(logits.T, idx))
    got = L.force_aware_infonce(zv, zt, torch.eye(7), tau)
    assert torch.allclose(got, expected, atol=1e-6)


def test_infonce_is_lower_for_matching_pairs():
    g = _gen(4)
    zv = F.normalize(torch.randn(6, 8, generator=g), dim=-1)
    matched = L.force_aware_infonce(zv, zv, torch.eye(6), 0.1)
    shuffled = L.force_aware_infonce(zv, zv[torch.randperm(6, generator=g)], torch.eye(6), 0.1)
    assert matched < shuffled


def test_infonce_tactile_to_visual_direction_uses_normalised_targets():
    """Both directions are cross-entropies against a distribution: for
    tactile sample j the target over visual samples is row j of the
    (symmetric-similarity) soft targets, which sums to 1."""
    g = _gen(5)
    zv = F.normalize(torch.randn(6, 4, generator=g), dim=-1)
    zt = F.normalize(torch.randn(6, 4, generator=g), dim=-1)
    sig = torch.rand(6, 3, generator=g)
    targets = L.force_aware_targets(sig, 1.0)  # soft enough to be far from the identity
    tau = 0.1
    logits = zv @ zt.T / tau
    v2t = -(targets * F.log_softmax(logits, dim=1)).sum(1).mean()
    # the similarity is symmetric, so the row softmax is also the t->v target
    t2v = -(targets * F.log_softmax(logits.T, dim=1)).sum(1).mean()
    got = L.force_aware_infonce(zv, zt, targets, tau)
    assert torch.allclose(got, 0.5 * (v2t + t2v), atol=1e-6), f"column sums of the targets: {targets.sum(0).tolist()}"


def test_sensor_signature_sums_per_sensor_and_flags_touch_free():
    f = torch.zeros(3, 3, 3)
    f[0, 0] = torch.tensor([3.0, 4.0, 0.0])  # |f| = 5 on sensor 0
    f[0, 2] = torch.tensor([0.0, 0.0, 2.0])  # |f| = 2 on sensor 1
    f[1, 1] = torch.tensor([1.0, 0.0, 0.0])  # |f| = 1 on sensor 0
    # sample 2 touch-free
    sig = L.sensor_signature(f, TOY_SENSOR, 2)
    assert torch.allclose(sig, torch.tensor([[5.0, 2.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]))


def test_soft_targets_rows_sum_to_one_and_own_best_match():
    g = _gen(6)
    f = torch.randn(8, 3, 3, generator=g)
    f[2] = 0.0
    f[5] = 0.0  # two touch-free samples
    f[6, 2] = 0.0  # sensor 1 idle here
    sig = L.sensor_signature(f, TOY_SENSOR, 2)
    for tau in (0.05, 0.1, 1.0):
        t = L.force_aware_targets(sig, tau)
        assert torch.allclose(t.sum(1), torch.ones(8), atol=1e-6)
        assert (t >= 0).all()
        diag = t.diagonal()
        assert (diag[:, None] >= t - 1e-7).all(), "a sample must be its own best match"
    # touch-free samples are alike: each is as good a match for the other as for itself
    t = L.force_aware_targets(sig, 0.1)
    assert t[2, 5].item() == pytest.approx(t[2, 2].item(), rel=1e-5)
    assert t[5, 2].item() == pytest.approx(t[5, 5].item(), rel=1e-5)
    # and far from any touched sample (cosine 0 vs 1 at temperature 0.1)
    touched = [0, 1, 3, 4, 6, 7]
    assert (t[2, touched] < 1e-3 * t[2, 2]).all()


def test_touch_free_signatures_have_cosine_one():
    f = torch.zeros(2, 3, 3)
    sig = L.sensor_signature(f, TOY_SENSOR, 2)
    cos = F.cosine_similarity(sig[0], sig[1], dim=0)
    assert cos.item() == pytest.approx(1.0)


# ----------------------------------------------------------------------------- relational
@pytest.mark.parametrize("batch", [6, 40])  # 40: cdist takes its matmul path above 25 rows
def test_relational_zero_for_identical_geometry(batch):
    g = _gen(7)
    zv = torch.randn(batch, 8, generator=g, dtype=torch.float64)
    q, _ = torch.linalg.qr(torch.randn(8, 8, generator=g, dtype=torch.float64))  # orthogonal
    assert L.relational_loss(zv, zv).item() == pytest.approx(0.0, abs=1e-9)
    assert L.relational_loss(zv, zv @ q).item() == pytest.approx(0.0, abs=1e-9)
    assert L.relational_loss(zv, 3.7 * zv).item() == pytest.approx(0.0, abs=1e-9)
    assert L.relational_loss(zv, 0.2 * zv @ q + 1.5).item() == pytest.approx(0.0, abs=1e-9)  # + translation
    other = torch.randn(batch, 8, generator=g, dtype=torch.float64)
    assert L.relational_loss(zv, other).item() > 1e-3
    # anisotropic scaling changes the geometry
    stretch = zv * torch.tensor([5.0, 1, 1, 1, 1, 1, 1, 1], dtype=torch.float64)
    assert L.relational_loss(zv, stretch).item() > 1e-3


def test_relational_gradients_finite_with_duplicate_rows():
    g = _gen(8)
    for batch in (6, 48):
        zv = torch.randn(batch, 8, generator=g)
        zv[1] = zv[0]  # e.g. two identical touch-free windows
        zv.requires_grad_(True)
        zt = torch.randn(batch, 8, generator=g, requires_grad=True)
        L.relational_loss(zv, zt).backward()
        assert torch.isfinite(zv.grad).all() and torch.isfinite(zt.grad).all()


# ----------------------------------------------------------------------------- all together
def _fake_output(b: int = 6, n: int = 3, s: int = 2, d: int = 5, lat: int = 4, p: int = 4, unaligned: bool = False, seed: int = 9):
    g = _gen(seed)

    def r(*shape):
        return torch.randn(*shape, generator=g)

    def gauss():
        return Gaussian(r(b, lat), r(b, lat) * 0.5)

    return MTNetOutput(
        forces_visual=r(b, n, 3) * 0.3,
        contact_visual=r(b, s),
        forces_tactile=r(b, n, 3) * 0.3,
        contact_tactile=r(b, s),
        z_visual=r(b, d),
        z_tactile=r(b, d),
        prior=gauss(),
        posterior_visual=None if unaligned else gauss(),
        posterior_tactile=gauss(),
        posterior_momentum=gauss(),
        proj_visual=F.normalize(r(b, p), dim=-1),
        proj_tactile=F.normalize(r(b, p), dim=-1),
    )


def _targets(b: int = 6, seed: int = 10):
    g = _gen(seed)
    forces = torch.randn(b, 3, 3, generator=g) * 0.3
    contact = (torch.rand(b, 2, generator=g) > 0.5).float()
    forces = forces * contact[:, TOY_SENSOR][..., None]
    return forces, contact


EXPECTED_KEYS = {
    "none": ALL_LOSSES,
    "unaligned": RECONSTRUCTION,
    "no_distribution": ALL_LOSSES - {"kl_momentum_prior", "kl_momentum_posterior"},
    "no_representational": ALL_LOSSES - {"infonce"},
    "no_relational": ALL_LOSSES - {"relational"},
}


def test_there_are_eleven_losses():
    assert len(ALL_LOSSES) == 11
    assert set(L.LOSS_NAMES) == ALL_LOSSES


@pytest.mark.parametrize("ablate", sorted(EXPECTED_KEYS))
def test_each_ablation_turns_off_exactly_its_terms(ablate):
    cfg = LossConfig(ablate=ablate)
    # the auxiliary touch-map loss is on in every variant
    assert set(cfg.active()) == EXPECTED_KEYS[ablate] | {"touch_map"}
    out = _fake_output(unaligned=ablate == "unaligned")  # without touch maps: no touch_map term
    forces, contact = _targets()
    terms = mtnet_losses(out, forces, contact, TOY_SENSOR, cfg)
    assert set(terms) == EXPECTED_KEYS[ablate] | {"total"}
    for name, value in terms.items():
        assert value.shape == () and torch.isfinite(value), name


def test_unknown_ablation_and_weight_are_refused():
    with pytest.raises(ValueError, match="unknown ablation"):
        LossConfig(ablate="no_everything")
    with pytest.raises(ValueError, match="unknown loss weights"):
        LossConfig(weights={"wmse_visual": 1.0, "not_a_loss": 1.0})


def test_zero_weight_drops_a_term():
    weights = LossConfig().weights | {"relational": 0.0, "kl_tactile": 0.0}
    cfg = LossConfig(weights=weights)
    terms = mtnet_losses(_fake_output(), *_targets(), TOY_SENSOR, cfg)
    assert set(terms) == ALL_LOSSES - {"relational", "kl_tactile"} | {"total"}


def test_total_is_the_weighted_sum_and_terms_match_their_functions():
    weights = {name: 0.1 * (i + 1) for i, name in enumerate(sorted(ALL_LOSSES))}  # all distinct
    cfg = LossConfig(weights=weights, contact_weight=4.0, force_scale=0.5, temperature=0.2, force_temperature=0.3)
    out = _fake_output()
    forces, contact = _targets()
    terms = mtnet_losses(out, forces, contact, TOY_SENSOR, cfg)
    expected_total = sum(weights[k] * terms[k] for k in ALL_LOSSES)
    assert torch.allclose(terms["total"], expected_total, atol=1e-6)

    # each term recomputed here from the definitions (forces in units of force_scale)
    s = 0.5
    w = 1.0 + 3.0 * contact[:, TOY_SENSOR]
    e_v = (out.forces_visual - forces) / s
    e_t = (out.forces_tactile - forces) / s
    den = 3 * w.sum()
    assert torch.allclose(terms["wmse_visual"], (e_v**2 * w[..., None]).sum() / den, atol=1e-6)
    assert torch.allclose(terms["wmae_visual"], (e_v.abs() * w[..., None]).sum() / den, atol=1e-6)
    assert torch.allclose(terms["wmse_tactile"], (e_t**2 * w[..., None]).sum() / den, atol=1e-6)
    assert torch.allclose(terms["wmae_tactile"], (e_t.abs() * w[..., None]).sum() / den, atol=1e-6)
    bce = 0.5 * (
        F.binary_cross_entropy_with_logits(out.contact_visual, contact) + F.binary_cross_entropy_with_logits(out.contact_tactile, contact)
    )
    assert torch.allclose(terms["bce_contact"], bce, atol=1e-6)

    def kl(q, p):
        qd = torch.distributions.Normal(q.mean, (0.5 * q.logvar).exp())
        pd = torch.distributions.Normal(p.mean, (0.5 * p.logvar).exp())
        return torch.distributions.kl_divergence(qd, pd).sum(-1).mean()

    std = Gaussian(torch.zeros_like(out.prior.mean), torch.zeros_like(out.prior.logvar))
    assert torch.allclose(terms["kl_visual"], kl(out.posterior_visual, out.prior), atol=1e-5)
    assert torch.allclose(terms["kl_tactile"], kl(out.posterior_tactile, std), atol=1e-5)
    assert torch.allclose(terms["kl_momentum_prior"], kl(out.posterior_momentum, out.prior), atol=1e-5)
    assert torch.allclose(terms["kl_momentum_posterior"], kl(out.posterior_momentum, out.posterior_visual), atol=1e-5)
    assert torch.allclose(terms["relational"], L.relational_loss(out.z_visual, out.z_tactile), atol=1e-6)
    assert terms["infonce"].item() > 0


def test_reconstruction_is_zero_for_perfect_predictions():
    out = _fake_output()
    forces, contact = _targets()
    out.forces_visual = forces.clone()
    out.forces_tactile = forces.clone()
    terms = mtnet_losses(out, forces, contact, TOY_SENSOR, LossConfig())
    for name in ("wmse_visual", "wmae_visual", "wmse_tactile", "wmae_tactile"):
        assert terms[name].item() == pytest.approx(0.0, abs=1e-9)


def test_momentum_kl_does_not_push_gradients_into_the_momentum_posterior():
    out = _fake_output()
    for gauss in (out.prior, out.posterior_visual, out.posterior_momentum):
        gauss.mean.requires_grad_(True)
        gauss.logvar.requires_grad_(True)
    forces, contact = _targets()
    only = {k: (1.0 if k in ("kl_momentum_prior", "kl_momentum_posterior") else 0.0) for k in ALL_LOSSES}
    terms = mtnet_losses(out, forces, contact, TOY_SENSOR, LossConfig(weights=only))
    assert set(terms) == {"kl_momentum_prior", "kl_momentum_posterior", "total"}
    terms["total"].backward()
    assert out.posterior_momentum.mean.grad is None and out.posterior_momentum.logvar.grad is None
    assert out.prior.mean.grad is not None and out.posterior_visual.mean.grad is not None


# ----------------------------------------------------------------------------- with the model
def _tiny_model(seed: int = 0):
    from mtnet.hand.robot import default_robot_hand
    from mtnet.models.mtnet import MTNet, MTNetConfig

    torch.manual_seed(seed)
    cfg = MTNetConfig(
        k=3, image_height=24, image_width=32, channels=(4, 8), feature_dim=16, latent_dim=8,
        tactile_hidden=(16, 16), decoder_hidden=16, taxel_frequencies=2, contrast_dim=8,
    )  # fmt: skip
    hand = default_robot_hand()
    return MTNet(hand, cfg), hand


@pytest.fixture(scope="module")
def model_and_batch():
    model, hand = _tiny_model()
    g = _gen(11)
    frames = torch.randint(0, 256, (4, 3, 3, 24, 32), dtype=torch.uint8, generator=g)
    contact = torch.zeros(4, hand.n_sensors)
    contact[0, 2] = contact[1, 5] = 1.0
    ts = torch.from_numpy(hand.taxel_sensor)
    forces = torch.randn(4, hand.n_taxels, 3, generator=g) * 0.2 * contact[:, ts][..., None]
    return model, hand, frames, forces, contact


def test_unaligned_model_decodes_from_the_prior(model_and_batch):
    model, _hand, frames, forces, contact = model_and_batch
    model.eval()
    with torch.no_grad():
        out = model(frames, forces, unaligned=True)
        assert out.posterior_visual is None
        f, c = model.decode(out.prior.mean)
        assert torch.allclose(out.forces_visual, f, atol=1e-6) and torch.allclose(out.contact_visual, c, atol=1e-6)
        aligned = model(frames, forces)
        assert aligned.posterior_visual is not None
        assert not torch.allclose(aligned.forces_visual, f)
    terms = mtnet_losses(out, forces, contact, model.taxel_sensor, LossConfig(ablate="unaligned"))
    assert set(terms) == RECONSTRUCTION | {"total"}


@pytest.mark.parametrize("ablate", sorted(EXPECTED_KEYS))
def test_ablations_on_a_real_forward_pass_backpropagate(model_and_batch, ablate):
    model, _hand, frames, forces, contact = model_and_batch
    model.train()
    out = model(frames, forces, unaligned=ablate == "unaligned")
    terms = mtnet_losses(out, forces, contact, model.taxel_sensor, LossConfig(ablate=ablate))
    assert set(terms) == EXPECTED_KEYS[ablate] | {"total"}
    model.zero_grad(set_to_none=True)
    terms["total"].backward()
    grads = [p.grad for p in model.parameters() if p.requires_grad]
    assert all(g is None or torch.isfinite(g).all() for g in grads)
    assert model.frame_encoder.stem[0].weight.grad is not None
    # the visual posterior head only learns when the model is aligned
    vp = model.visual_posterior_head.net[0].weight.grad
    assert (vp is None) == (ablate == "unaligned")


def test_touch_map_loss_is_balanced_bce_plus_evidence():
    logits = torch.tensor([[[[2.0, -1.0]]]])  # (F, S, h, w) = (1, 1, 1, 2)
    target = torch.tensor([[[[1, 0]]]], dtype=torch.uint8)
    # balanced: half the touched cell's -log(sigmoid(2)), half the other's -log(1 - sigmoid(-1));
    # plus the sensor's evidence (the map's maximum, 2) against "touched": -log(sigmoid(2))
    expected = 0.5 * math.log1p(math.exp(-2.0)) + 0.5 * math.log1p(math.exp(-1.0)) + math.log1p(math.exp(-2.0))
    assert L.touch_map_loss(logits, target).item() == pytest.approx(expected, rel=1e-6)
    # all-negative predictions do not get away with a sparse map
    sparse = torch.zeros(1, 1, 100, 100, dtype=torch.uint8)
    sparse[0, 0, 5, 5] = 1
    assert L.touch_map_loss(torch.full((1, 1, 100, 100), -10.0), sparse).item() > 4.9


def test_touch_map_loss_leaves_out_frames_whose_map_is_unknown():
    from mtnet.data.touch_maps import UNKNOWN

    torch.manual_seed(0)
    logits = torch.randn(3, 2, 4, 4, requires_grad=True)
    target = (torch.rand(3, 2, 4, 4) < 0.2).to(torch.uint8)
    target[1] = UNKNOWN  # frame 1 has no camera calibration: neither touched nor untouched
    mixed = L.touch_map_loss(logits, target)
    assert mixed.item() == pytest.approx(L.touch_map_loss(logits[[0, 2]], target[[0, 2]]).item(), rel=1e-6)
    mixed.backward()
    assert logits.grad[1].abs().sum() == 0 and logits.grad[0].abs().sum() > 0
    # a batch with no known map at all costs nothing and still backpropagates
    none = L.touch_map_loss(logits, torch.full_like(target, UNKNOWN))
    assert none.item() == 0.0 and none.requires_grad


def test_touch_map_term_present_when_the_output_has_maps():
    out = _fake_output()
    out.extra.update(touch_logits=torch.zeros(3, 2, 2, 2), touch_target=torch.zeros(3, 2, 2, 2, dtype=torch.uint8))
    forces, contact = _targets()
    terms = mtnet_losses(out, forces, contact, TOY_SENSOR, LossConfig())
    assert terms["touch_map"].item() == pytest.approx(2 * math.log(2.0), rel=1e-6)  # dense + evidence, both at logit 0
    off = mtnet_losses(out, forces, contact, TOY_SENSOR, LossConfig(weights={**LossConfig().weights, "touch_map": 0.0}))
    assert "touch_map" not in off


def test_hard_negative_weights_favour_near_misses_and_keep_the_balance():
    contact = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    closeness = torch.tensor([[1.0, 0.5, 0.0], [float("nan"), 1.0, 1.0]])
    w = L.hard_negative_weights(contact, closeness, strength=2.0)
    # touch-free raw weights 1 + 2c: 2, 1, 1 (NaN counts as far), 3; scaled by 4 / 7 to a mean of 1
    expected = torch.tensor([[1.0, 8 / 7, 4 / 7], [4 / 7, 12 / 7, 1.0]])
    assert torch.allclose(w, expected, atol=1e-6)
    assert w[contact == 0].mean().item() == pytest.approx(1.0, rel=1e-6)
    assert torch.equal(L.hard_negative_weights(contact, closeness, 0.0), torch.ones(2, 3))
    assert torch.equal(L.hard_negative_weights(torch.ones(2, 3), closeness, 2.0), torch.ones(2, 3))
    with pytest.raises(ValueError, match="hard_negative_weight"):
        LossConfig(hard_negative_weight=-1.0)


def test_hard_negatives_weight_the_visual_contact_bce_and_the_touch_evidence_only():
    forces, contact = _targets()
    g = _gen(3)
    out = _fake_output()
    maps = torch.randn(2, 6, 2, 2, 2, generator=g)  # two "runs" of 6 frames, 2 sensors, 2 x 2 cells
    target = (torch.rand(2, 6, 2, 2, 2, generator=g) < 0.3).to(torch.uint8)
    closeness = torch.rand(2, 6, 2, generator=g)
    window_closeness = closeness[:, 3:].flatten(0, 1)  # windows of 4 frames: the last 3 frames of each run
    out.extra.update(touch_logits=maps.flatten(0, 1), touch_target=target.flatten(0, 1),
                     closeness=closeness.flatten(0, 1), window_closeness=window_closeness)
    plain = mtnet_losses(out, forces, contact, TOY_SENSOR, LossConfig())
    hard = mtnet_losses(out, forces, contact, TOY_SENSOR, LossConfig(hard_negative_weight=3.0))

    def bce(x, y, w=None):
        return F.binary_cross_entropy_with_logits(x, y, weight=w).item()

    cw = L.hard_negative_weights(contact, window_closeness, 3.0)
    assert hard["bce_contact"].item() == pytest.approx(0.5 * (bce(out.contact_visual, contact, cw) + bce(out.contact_tactile, contact)), rel=1e-6)
    assert plain["bce_contact"].item() == pytest.approx(0.5 * (bce(out.contact_visual, contact) + bce(out.contact_tactile, contact)), rel=1e-6)
    touched = target.flatten(0, 1).flatten(2).amax(2).float()
    ew = L.hard_negative_weights(touched, closeness.flatten(0, 1), 3.0)
    assert hard["touch_map"].item() == pytest.approx(L.touch_map_loss(maps.flatten(0, 1), target.flatten(0, 1), ew).item(), rel=1e-6)
    assert hard["touch_map"].item() != pytest.approx(plain["touch_map"].item(), rel=1e-4)
    for name in ("wmse_visual", "infonce", "kl_visual"):  # nothing else moves
        assert hard[name].item() == plain[name].item()
    del out.extra["window_closeness"]  # no closeness in the batch: the weighting has nothing to act on
    assert mtnet_losses(out, forces, contact, TOY_SENSOR, LossConfig(hard_negative_weight=3.0))["bce_contact"].item() == plain["bce_contact"].item()


def test_sensor_peaks_take_each_sensors_largest_taxel_and_only_it_gets_gradient():
    forces = torch.tensor([[[3.0, 4.0, 0.0], [0.0, 0.0, 0.5], [0.0, 0.2, 0.0]]], requires_grad=True)  # magnitudes 5, 0.5, 0.2
    peaks = L.sensor_peaks(forces, TOY_SENSOR, 2)  # taxels 0 and 1 on sensor 0, taxel 2 on sensor 1
    assert torch.allclose(peaks, torch.tensor([[5.0, 0.2]]))
    peaks.sum().backward()
    assert torch.allclose(forces.grad[0, 0], torch.tensor([0.6, 0.8, 0.0]))  # d|f|/df = f / |f|
    assert forces.grad[0, 1].abs().sum() == 0
    zero = torch.zeros(1, 3, 3, requires_grad=True)
    L.sensor_peaks(zero, TOY_SENSOR, 2).sum().backward()
    assert torch.isfinite(zero.grad).all()


def test_peak_loss_is_a_balanced_hinge_on_both_sides():
    contact = torch.tensor([[1.0, 0.0], [1.0, 0.0]])
    # touched peaks 1.5 and 3 against high 2: hinge 0.5 and 0; untouched 0.7 and 0.1 against low 0.5: 0.2 and 0
    peaks = torch.tensor([[1.5, 0.7], [3.0, 0.1]])
    assert L.peak_loss(peaks, contact, 2.0, 0.5).item() == pytest.approx(0.5 * 0.25 + 0.5 * 0.1)
    # nothing touched: all of it on the untouched sensors
    assert L.peak_loss(torch.tensor([[0.9, 0.1]]), torch.zeros(1, 2), 2.0, 0.5).item() == pytest.approx(0.2)
    # peaks past their margins cost nothing
    assert L.peak_loss(torch.tensor([[2.5, 0.4]]), torch.tensor([[1.0, 0.0]]), 2.0, 0.5).item() == 0.0


def test_peak_term_is_off_by_default_and_averages_the_visual_and_tactile_paths():
    forces, contact = _targets()
    assert "peak" not in mtnet_losses(_fake_output(), forces, contact, TOY_SENSOR, LossConfig())
    cfg = LossConfig(weights={**LossConfig().weights, "peak": 2.0}, force_scale=0.5, prior_decode=0.0)
    out = _fake_output()
    terms = mtnet_losses(out, forces, contact, TOY_SENSOR, cfg)

    def hinge(f):
        return L.peak_loss(L.sensor_peaks(f / 0.5, TOY_SENSOR, 2), contact, 2.0, 0.5)

    assert terms["peak"].item() == pytest.approx(0.5 * (hinge(out.forces_visual) + hinge(out.forces_tactile)).item(), rel=1e-6)
    cfg.peak_visual = False
    assert mtnet_losses(out, forces, contact, TOY_SENSOR, cfg)["peak"].item() == pytest.approx(hinge(out.forces_tactile).item(), rel=1e-6)
    with pytest.raises(ValueError, match="peak margins"):
        LossConfig(peak_low=1.2)


def test_proximity_loss_is_bce_on_soft_targets_leaving_unknown_out():
    logits = torch.tensor([[0.0, 2.0], [-1.0, 0.5]], requires_grad=True)
    target = torch.tensor([[0.25, 1.0], [float("nan"), 0.0]])

    def bce(x, y):
        p = 1 / (1 + math.exp(-x))
        return -(y * math.log(p) + (1 - y) * math.log(1 - p))

    expected = (bce(0.0, 0.25) + bce(2.0, 1.0) + bce(0.5, 0.0)) / 3
    value = L.proximity_loss(logits, target)
    assert value.item() == pytest.approx(expected, rel=1e-6)
    value.backward()
    assert logits.grad[1, 0] == 0  # the unknown entry gets no gradient
    # nothing known: zero, and backward still runs
    none = L.proximity_loss(logits, torch.full((2, 2), float("nan")))
    assert none.item() == 0.0
    none.backward()


def test_proximity_term_is_off_by_default_and_taken_when_weighted():
    forces, contact = _targets()
    out = _fake_output()
    out.extra.update(proximity_logits=torch.zeros(6, 2), proximity_target=torch.full((6, 2), 0.5))
    assert "proximity" not in mtnet_losses(out, forces, contact, TOY_SENSOR, LossConfig())
    cfg = LossConfig(weights={**LossConfig().weights, "proximity": 2.0})
    terms = mtnet_losses(out, forces, contact, TOY_SENSOR, cfg)
    assert terms["proximity"].item() == pytest.approx(math.log(2), rel=1e-6)
    without = mtnet_losses(out, forces, contact, TOY_SENSOR, LossConfig())
    assert (terms["total"] - without["total"]).item() == pytest.approx(2.0 * math.log(2), rel=1e-5)
