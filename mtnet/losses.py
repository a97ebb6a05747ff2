"""The eleven MTNet losses (DESIGN.md section 5), each a small function.

| # | name | group |
|---|---|---|
| 1 | ``wmse_visual`` | reconstruction |
| 2 | ``wmae_visual`` | reconstruction |
| 3 | ``wmse_tactile`` | reconstruction |
| 4 | ``wmae_tactile`` | reconstruction |
| 5 | ``bce_contact`` | reconstruction |
| 6 | ``kl_visual`` KL(q_v || p_v) | distribution |
| 7 | ``kl_tactile`` KL(q_t || N(0, I)) | distribution |
| 8 | ``kl_momentum_prior`` KL(q̄_t || p_v) | distribution |
| 9 | ``kl_momentum_posterior`` KL(q̄_t || q_v) | distribution |
| 10 | ``infonce`` force-aware InfoNCE of Z_v and Z_t | representational |
| 11 | ``relational`` pairwise-distance discrepancy of Z_v and Z_t | relational |

Beside them one auxiliary loss, ``touch_map``: BCE of the visual encoder's
per-sensor touch maps against where the touched taxels project in the image
(dense supervision of the visual pathway, which the paper does not have;
weight 0 turns it off). No ablation switches it: every variant has it.
A second, ``peak`` (off by default), is a hinge on each sensor's largest
predicted taxel force, the quantity the contact threshold is applied to:
above ``peak_high`` thresholds where the sensor is touched, below
``peak_low`` where it is not. A third, ``proximity`` (off by default; it
needs the model's proximity head), is the BCE of each frame's per-sensor
closeness logits against how near the sensor is to an object
(:mod:`mtnet.data.proximity`: 1 at contact, 0 at 30 mm or more). The same
closeness can instead weight the frames' touch decisions
(``hard_negative_weight``, off by default): touch-free sensor-frames near an
object count more in the touch evidence's and the visual contact BCE.

Ablations (Table S1) switch groups off: ``no_distribution`` drops 8-9,
``no_representational`` drops 10, ``no_relational`` drops 11, ``unaligned``
keeps the five reconstruction losses only (and the model decodes the visual
path from p_v directly).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
import torch.nn.functional as F

from mtnet.data.touch_maps import UNKNOWN

LOSS_NAMES = (
    "wmse_visual",
    "wmae_visual",
    "wmse_tactile",
    "wmae_tactile",
    "bce_contact",
    "kl_visual",
    "kl_tactile",
    "kl_momentum_prior",
    "kl_momentum_posterior",
    "infonce",
    "relational",
)
AUX_LOSSES = ("touch_map", "peak", "proximity")
GROUPS = {
    "reconstruction": LOSS_NAMES[:5],
    "distribution": LOSS_NAMES[5:9],
    "representational": ("infonce",),
    "relational": ("relational",),
}
ABLATIONS = {
    "none": (),
    "unaligned": LOSS_NAMES[5:],
    "no_distribution": ("kl_momentum_prior", "kl_momentum_posterior"),
    "no_representational": ("infonce",),
    "no_relational": ("relational",),
}


@dataclass
class LossConfig:
    weights: dict[str, float] = field(
        default_factory=lambda: {
            "wmse_visual": 1.0,
            "wmae_visual": 1.0,
            "wmse_tactile": 1.0,
            "wmae_tactile": 1.0,
            "bce_contact": 1.0,
            "kl_visual": 0.1,
            "kl_tactile": 0.001,
            "kl_momentum_prior": 0.1,
            "kl_momentum_posterior": 0.05,
            "infonce": 0.1,
            "relational": 0.1,
            "touch_map": 1.0,
            "peak": 0.0,
            "proximity": 0.0,
        }
    )
    contact_weight: float = 10.0  # weight of taxels on sensors in contact, background 1
    force_scale: float = 0.05  # newtons (the contact threshold): reconstruction errors are taken on forces / force_scale
    temperature: float = 0.1  # InfoNCE logits
    force_temperature: float = 0.1  # softness of the force-aware targets
    # share of the visual reconstruction (losses 1, 2 and the visual BCE) taken
    # on the decode of p_v's mean rather than of q_v: 0 is the plain CVAE, 1
    # the prior alone (Sohn et al. 2015's hybrid CVAE/GSNN objective)
    prior_decode: float = 0.5
    # the ``peak`` hinge's margins, in contact thresholds (force_scale): a
    # touched sensor's largest taxel is pushed above peak_high, an untouched
    # one's below peak_low
    peak_high: float = 2.0
    peak_low: float = 0.5
    # False takes the peak hinge on the tactile path alone: it then shapes
    # the shared decoder without pushing the frames' own contact decisions
    peak_visual: bool = True
    # hard negatives: how much more a touch-free sensor-frame counts in the
    # frames' touch decisions (the touch maps' per-sensor evidence and the
    # visual and prior contact BCE) per unit of its closeness to an object
    # (mtnet.data.proximity: 1 at contact, 0 at 30 mm or more); 0 is off.
    # At 4 it cost 0.035 T-IoU on unseen scenes, 0.022 from step 1,500 (docs/model.md, runs 44-45)
    hard_negative_weight: float = 0.0
    ablate: str = "none"

    def __post_init__(self) -> None:
        if self.ablate not in ABLATIONS:
            raise ValueError(f"unknown ablation {self.ablate!r}; choose one of {', '.join(ABLATIONS)}")
        unknown = set(self.weights) - set(LOSS_NAMES) - set(AUX_LOSSES)
        if unknown:
            raise ValueError(f"unknown loss weights: {', '.join(sorted(unknown))}")
        if self.hard_negative_weight < 0:
            raise ValueError(f"hard_negative_weight must be >= 0, got {self.hard_negative_weight}")
        if not 0.0 <= self.peak_low < 1.0 < self.peak_high:
            raise ValueError(f"peak margins must satisfy 0 <= peak_low < 1 < peak_high (in contact thresholds); got {self.peak_low}, {self.peak_high}")

    def active(self) -> tuple[str, ...]:
        """The losses this configuration trains with."""
        off = set(ABLATIONS[self.ablate])
        return tuple(n for n in (*LOSS_NAMES, *AUX_LOSSES) if n not in off and self.weights.get(n, 0.0) != 0.0)

    def to_dict(self) -> dict:
        return asdict(self)


# ----------------------------------------------------------------- reconstruction
def taxel_weights(contact: torch.Tensor, taxel_sensor: torch.Tensor, contact_weight: float) -> torch.Tensor:
    """(B, S) contact states -> (B, N) weights: ``contact_weight`` on taxels of
    sensors in contact, 1 elsewhere."""
    return 1.0 + (contact_weight - 1.0) * contact[:, taxel_sensor].float()


def weighted_mse(pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Contact-weighted MSE over (B, N, 3): sum_i w_i |e_i|^2 / (3 sum_i w_i)."""
    return ((pred - target) ** 2 * weights[..., None]).sum() / (3 * weights.sum())


def weighted_mae(pred: torch.Tensor, target: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    return ((pred - target).abs() * weights[..., None]).sum() / (3 * weights.sum())


def contact_bce(logits: torch.Tensor, contact: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """BCE of (B, S) contact logits; ``weight`` (B, S), if given, weights
    each entry (see :func:`hard_negative_weights`)."""
    return F.binary_cross_entropy_with_logits(logits, contact.to(logits.dtype), weight=weight)


def hard_negative_weights(contact: torch.Tensor, closeness: torch.Tensor, strength: float) -> torch.Tensor:
    """Per-entry weights for a touch decision's BCE, (..., S) like
    ``contact``: 1 where touched; ``1 + strength * closeness`` where not,
    then scaled so the touch-free entries keep a mean weight of 1. So the
    near-but-not-touching sensor-frames count more than the far ones while
    touched against touch-free keeps the balance it had. Unknown closeness
    (NaN: a recording without object poses) counts as far."""
    touched = contact.bool()
    c = torch.nan_to_num(closeness.to(torch.float32), nan=0.0).clamp(0.0, 1.0)
    raw = torch.where(touched, torch.zeros_like(c), 1.0 + strength * c)
    n_free = (~touched).sum()
    if n_free == 0:
        return torch.ones_like(c)
    return torch.where(touched, torch.ones_like(c), raw * (n_free / raw.sum()))


# ----------------------------------------------------------------- distribution
def kl_gaussians(mean_q: torch.Tensor, logvar_q: torch.Tensor, mean_p: torch.Tensor, logvar_p: torch.Tensor) -> torch.Tensor:
    """KL(q || p) of diagonal Gaussians, summed over dimensions, mean over the batch."""
    kl = 0.5 * (logvar_p - logvar_q + (logvar_q.exp() + (mean_q - mean_p) ** 2) / logvar_p.exp() - 1.0)
    return kl.sum(-1).mean()


def kl_standard_normal(mean: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    return kl_gaussians(mean, logvar, torch.zeros_like(mean), torch.zeros_like(logvar))


# ----------------------------------------------------------------- representational
def sensor_signature(forces: torch.Tensor, taxel_sensor: torch.Tensor, n_sensors: int) -> torch.Tensor:
    """(B, N, 3) forces -> (B, S + 1) sensor-level force sums plus a
    "no contact" component, so two touch-free samples count as alike."""
    mag = forces.norm(dim=-1)
    per_sensor = torch.zeros(forces.shape[0], n_sensors, device=forces.device, dtype=forces.dtype)
    per_sensor.index_add_(1, taxel_sensor, mag)
    idle = (per_sensor.sum(1, keepdim=True) < 1e-6).to(forces.dtype)
    return torch.cat([per_sensor, idle], dim=1)


def force_aware_targets(signature: torch.Tensor, temperature: float) -> torch.Tensor:
    """Soft InfoNCE targets: row-softmax of the cosine similarity of the
    samples' sensor-level forces; a sample is always its own best match."""
    sig = F.normalize(signature, dim=-1)
    sim = sig @ sig.T
    return torch.softmax(sim / temperature, dim=1)


def force_aware_infonce(z_v: torch.Tensor, z_t: torch.Tensor, targets: torch.Tensor, temperature: float) -> torch.Tensor:
    """In-batch contrast of unit-norm projections (B, P): cross-entropy of the
    similarity logits against the soft targets, both directions."""
    logits = z_v @ z_t.T / temperature
    v2t = -(targets * F.log_softmax(logits, dim=1)).sum(1).mean()
    # the targets are symmetric (a similarity's row-softmax), so the same rows
    # serve the tactile-to-visual direction
    t2v = -(targets * F.log_softmax(logits.T, dim=1)).sum(1).mean()
    return 0.5 * (v2t + t2v)


# ----------------------------------------------------------------- relational
def normalized_distances(z: torch.Tensor) -> torch.Tensor:
    """(B, D) -> (B, B) pairwise Euclidean distances divided by their mean."""
    d = torch.cdist(z, z)
    return d / d.mean().clamp_min(1e-8)


def relational_loss(z_v: torch.Tensor, z_t: torch.Tensor) -> torch.Tensor:
    """Mean squared difference of the batch's normalised distance matrices."""
    return ((normalized_distances(z_v) - normalized_distances(z_t)) ** 2).mean()


# ----------------------------------------------------------------- auxiliary
def touch_map_loss(logits: torch.Tensor, target: torch.Tensor, evidence_weight: torch.Tensor | None = None) -> torch.Tensor:
    """Class-balanced BCE of per-sensor touch-map logits (F, S, h, w) against
    0/1 maps: the mean over touched cells and the mean over the others, half
    each. Touched cells are about one in 10,000 of a batch's; a plain (or a
    fixed-weight) BCE is then minimised by predicting no touch anywhere.
    Frames whose map is unknown (every cell ``UNKNOWN``: a recording without
    a camera calibration) are left out; with none known the loss is zero.
    ``evidence_weight`` (F, S), if given, weights the per-sensor evidence
    term (:func:`hard_negative_weights`)."""
    known = (target != UNKNOWN).flatten(1).all(1)
    if not bool(known.all()):
        logits, target = logits[known], target[known]
        evidence_weight = None if evidence_weight is None else evidence_weight[known]
        if target.numel() == 0:
            return logits.sum() * 0.0  # zero, with a gradient path, so the step's backward still runs
    target = target.to(logits.dtype)
    if logits.shape[-2:] != target.shape[-2:]:  # an encoder whose map is not at stride 8: compare on the coarser grid
        size = tuple(min(a, b) for a, b in zip(logits.shape[-2:], target.shape[-2:]))
        logits, target = F.adaptive_max_pool2d(logits, size), F.adaptive_max_pool2d(target, size)
    bce = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    pos = target.sum()
    negatives = (bce * (1 - target)).sum() / (target.numel() - pos).clamp_min(1)
    dense = negatives if pos == 0 else 0.5 * (bce * target).sum() / pos + 0.5 * negatives
    # and per (frame, sensor): the map's maximum is the sensor's touch
    # evidence, so it must say "touched" exactly when the sensor is
    # (multiple-instance learning; a stray hot cell costs here, not above)
    evidence = F.binary_cross_entropy_with_logits(logits.amax(dim=(2, 3)), target.amax(dim=(2, 3)), weight=evidence_weight)
    return dense + evidence


def sensor_peaks(forces: torch.Tensor, taxel_sensor: torch.Tensor, n_sensors: int) -> torch.Tensor:
    """(B, N, 3) forces -> (B, S) largest taxel magnitude per sensor (the
    gradient reaches the largest taxel alone)."""
    mag = (forces.pow(2).sum(-1) + 1e-12).sqrt()  # no NaN gradient at a zero force
    index = taxel_sensor.expand(forces.shape[0], -1)
    return torch.zeros(forces.shape[0], n_sensors, dtype=forces.dtype, device=forces.device).scatter_reduce(1, index, mag, "amax")


def peak_loss(peaks: torch.Tensor, contact: torch.Tensor, high: float, low: float) -> torch.Tensor:
    """Class-balanced hinge on (B, S) sensor peaks (in contact thresholds):
    ``relu(high - peak)`` on touched sensors and ``relu(peak - low)`` on the
    others, half each (all of it on the others when nothing is touched).
    Decoding under an uncertain latent spreads a touch over many taxels, so
    the largest one falls towards the threshold even where the sum is right;
    this term asks for the decision the metrics take, with a margin."""
    touched = contact.bool()
    below = F.relu(peaks - low)[~touched]
    negatives = below.mean() if below.numel() else peaks.sum() * 0.0
    if not bool(touched.any()):
        return negatives
    return 0.5 * F.relu(high - peaks)[touched].mean() + 0.5 * negatives


def proximity_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """BCE of per-frame, per-sensor closeness logits (F, S) against soft
    targets in [0, 1] (NaN where unknown: an imported recording has no
    object poses; those entries are left out, and with none known the loss
    is zero)."""
    known = torch.isfinite(target)
    if not bool(known.any()):
        return logits.sum() * 0.0  # zero, with a gradient path
    return F.binary_cross_entropy_with_logits(logits[known], target[known].to(logits.dtype))


# ----------------------------------------------------------------- all together
def _scaled(x: torch.Tensor | None, s: float) -> torch.Tensor | None:
    return None if x is None else x / s


def mtnet_losses(out, target_forces: torch.Tensor, target_contact: torch.Tensor, taxel_sensor: torch.Tensor, cfg: LossConfig) -> dict[str, torch.Tensor]:
    """Every active loss of a training pass (an ``MTNetOutput``), unweighted,
    plus ``total`` (the weighted sum). Inactive losses are absent."""
    active = cfg.active()
    n_sensors = target_contact.shape[1]
    w = taxel_weights(target_contact, taxel_sensor, cfg.contact_weight)
    s = cfg.force_scale
    t = target_forces / s
    terms: dict[str, torch.Tensor] = {}

    def want(name: str) -> bool:
        return name in active

    a = cfg.prior_decode if out.forces_prior is not None else 0.0
    hard = cfg.hard_negative_weight > 0 and "window_closeness" in out.extra
    contact_weight = hard_negative_weights(target_contact, out.extra["window_closeness"], cfg.hard_negative_weight) if hard else None

    def visual(loss, pred_visual, pred_prior, *rest):
        value = loss(pred_visual, *rest)
        return value if a == 0.0 else (1.0 - a) * value + a * loss(pred_prior, *rest)

    if want("wmse_visual"):
        terms["wmse_visual"] = visual(weighted_mse, out.forces_visual / s, _scaled(out.forces_prior, s), t, w)
    if want("wmae_visual"):
        terms["wmae_visual"] = visual(weighted_mae, out.forces_visual / s, _scaled(out.forces_prior, s), t, w)
    if want("wmse_tactile"):
        terms["wmse_tactile"] = weighted_mse(out.forces_tactile / s, t, w)
    if want("wmae_tactile"):
        terms["wmae_tactile"] = weighted_mae(out.forces_tactile / s, t, w)
    if want("bce_contact"):
        # the tactile path sees the true forces, where a near miss has none: its negatives stay unweighted
        terms["bce_contact"] = 0.5 * (visual(contact_bce, out.contact_visual, out.contact_prior, target_contact, contact_weight) + contact_bce(out.contact_tactile, target_contact))
    qv, qt, qb, pv = out.posterior_visual, out.posterior_tactile, out.posterior_momentum, out.prior
    if want("kl_visual") and qv is not None:
        terms["kl_visual"] = kl_gaussians(qv.mean, qv.logvar, pv.mean, pv.logvar)
    if want("kl_tactile"):
        terms["kl_tactile"] = kl_standard_normal(qt.mean, qt.logvar)
    if want("kl_momentum_prior"):
        terms["kl_momentum_prior"] = kl_gaussians(qb.mean.detach(), qb.logvar.detach(), pv.mean, pv.logvar)
    if want("kl_momentum_posterior") and qv is not None:
        terms["kl_momentum_posterior"] = kl_gaussians(qb.mean.detach(), qb.logvar.detach(), qv.mean, qv.logvar)
    if want("infonce"):
        targets = force_aware_targets(sensor_signature(target_forces, taxel_sensor, n_sensors), cfg.force_temperature)
        terms["infonce"] = force_aware_infonce(out.proj_visual, out.proj_tactile, targets, cfg.temperature)
    if want("relational"):
        terms["relational"] = relational_loss(out.z_visual, out.z_tactile)
    if want("peak"):
        def hinge(forces):
            return peak_loss(sensor_peaks(forces / s, taxel_sensor, n_sensors), target_contact, cfg.peak_high, cfg.peak_low)

        tactile_peak = hinge(out.forces_tactile)
        terms["peak"] = 0.5 * (visual(hinge, out.forces_visual, out.forces_prior) + tactile_peak) if cfg.peak_visual else tactile_peak
    if want("touch_map") and "touch_logits" in out.extra:
        evidence_weight = None
        if hard:
            touched = (out.extra["touch_target"] == 1).flatten(2).any(2)  # (F, S); UNKNOWN frames are dropped inside
            evidence_weight = hard_negative_weights(touched, out.extra["closeness"], cfg.hard_negative_weight)
        terms["touch_map"] = touch_map_loss(out.extra["touch_logits"], out.extra["touch_target"], evidence_weight)
    if want("proximity") and "proximity_logits" in out.extra:
        terms["proximity"] = proximity_loss(out.extra["proximity_logits"], out.extra["proximity_target"])
    terms["total"] = sum(cfg.weights[name] * value for name, value in terms.items())
    return terms
