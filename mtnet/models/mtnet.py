"""MTNet: visual and tactile pathways meeting in one latent space (DESIGN.md section 5).

Shapes: B batch, K frames, N taxels, S sensors, D feature size, L latent size.

* Visual pathway ``E_v``: a ResNet applied to every frame (shared weights),
  then temporal fusion of the K per-frame features into ``Z_v`` (B, D).
  Frames are encoded one by one so a stream can reuse the last K-1.
* Tactile pathway ``E_t``: a PointNet over the taxels, per taxel
  ``[x_i, f_i, |f_i|]``, shared MLP, max and mean pooling -> ``Z_t`` (B, D).
* Latent heads, diagonal Gaussians: visual prior ``p_v(z | Z_v)``, visual
  posterior ``q_v(z | Z_v, Z_t)``, tactile posterior ``q_t(z | Z_t)``; an EMA
  copy of the tactile pathway and head gives ``q̄_t``.
* Shared decoder ``D(z, x_i) -> f_i`` for every taxel, conditioned on its
  canonical coordinates; a contact head ``C(z) -> S`` logits; the taxel
  output is multiplied by its sensor's contact probability.
* Inference uses the mean of ``p_v`` alone.

Every size that depends on the hand (N, S, the taxel coordinates) comes from
the :class:`~mtnet.hand.description.HandDescription` given at construction.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mtnet.models.resnet import ResNetEncoder

CONTACT_THRESHOLD = 0.05  # newtons; the tactile encoder's force unit


@dataclass
class MTNetConfig:
    k: int = 5
    image_height: int = 120
    image_width: int = 160
    channels: tuple[int, ...] = (16, 32, 64, 128)
    blocks_per_stage: int | tuple[int, ...] = 1  # one count for every stage, or one per stage
    spatial_channels: int = 16  # per-frame feature: a 4 x 5 grid of this many channels (0: global pooling)
    touch_map_top_down: bool = False  # the last stage's map, upsampled, added to the one the touch maps read
    # pixels per touch-map cell: 8 reads the stride-8 stage; 4 a finer map, the
    # stride-8 one upsampled plus the stride-4 stage's (docs/model.md, run 48)
    touch_map_stride: int = 8
    # per-sensor closeness maps beside the touch maps (how near each pad is to
    # an object, trained by the ``proximity`` loss; docs/model.md, run 36)
    proximity_head: bool = False
    feature_dim: int = 128
    latent_dim: int = 32
    tactile_hidden: tuple[int, ...] = (64, 128)
    decoder_hidden: int = 128
    decoder_rank: int = 64
    taxel_frequencies: int = 6
    contrast_dim: int = 64
    force_scale: float = 0.5  # newtons: forces are divided by it inside the model
    ema_momentum: float = 0.99
    # training decodes a sample of each latent (the CVAE's reparameterisation);
    # False decodes their means, the KL terms still shaping the posteriors
    # (docs/model.md, run 32: the posteriors then decode better, the prior worse)
    decode_samples: bool = True

    def to_dict(self) -> dict:
        d = asdict(self)
        d["channels"] = list(self.channels)
        d["tactile_hidden"] = list(self.tactile_hidden)
        if not isinstance(self.blocks_per_stage, int):
            d["blocks_per_stage"] = list(self.blocks_per_stage)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "MTNetConfig":
        d = dict(d)
        for key in ("channels", "tactile_hidden", "blocks_per_stage"):
            if isinstance(d.get(key), list):
                d[key] = tuple(d[key])
        return cls(**d)


@dataclass
class Gaussian:
    """A diagonal Gaussian: mean and log-variance, (B, L) each."""

    mean: torch.Tensor
    logvar: torch.Tensor

    def sample(self) -> torch.Tensor:
        return self.mean + torch.randn_like(self.mean) * torch.exp(0.5 * self.logvar)

    def detach(self) -> "Gaussian":
        return Gaussian(self.mean.detach(), self.logvar.detach())


def mlp(sizes: list[int], last_activation: bool = False) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(nn.Linear(a, b))
        if i < len(sizes) - 2 or last_activation:
            layers.append(nn.SiLU())
    return nn.Sequential(*layers)


class GaussianHead(nn.Module):
    def __init__(self, din: int, latent: int, hidden: int, init_logvar: float = -5.0):
        super().__init__()
        self.net = mlp([din, hidden, 2 * latent])
        # Start with small variances: with unit variance the samples' noise
        # drowns the signal and the decoder first learns to predict zeros.
        with torch.no_grad():
            self.net[-1].bias[latent:].fill_(init_logvar)

    def forward(self, x: torch.Tensor) -> Gaussian:
        mean, logvar = self.net(x).chunk(2, dim=-1)
        return Gaussian(mean, logvar.clamp(-10.0, 6.0))


def taxel_geometry(hand) -> tuple[np.ndarray, np.ndarray]:
    """Canonical taxel coordinates normalised to about [-1, 1], and sensor ids."""
    pos = hand.taxel_pos
    centre = (pos.max(0) + pos.min(0)) / 2
    scale = (pos.max(0) - pos.min(0)).max() / 2
    return ((pos - centre) / scale).astype(np.float32), hand.taxel_sensor.astype(np.int64)


def fourier_features(coords: torch.Tensor, frequencies: int) -> torch.Tensor:
    """[x, sin(2^k pi x), cos(2^k pi x)] for k < ``frequencies``, per coordinate."""
    freqs = (2.0 ** torch.arange(frequencies, device=coords.device, dtype=coords.dtype)) * math.pi
    angles = coords[..., None] * freqs  # (..., 3, F)
    return torch.cat([coords, angles.sin().flatten(-2), angles.cos().flatten(-2)], dim=-1)


class TactileEncoder(nn.Module):
    """PointNet over the taxels: per taxel [x_i, f_i, |f_i|] -> shared MLP ->
    pooling.

    Touch is sparse (a few dozen of 1,140 taxels), so each taxel's feature is
    gated by how much force it carries (tanh(|f| / 0.02 N)) before max and
    mean pooling: otherwise the untouched taxels' coordinate features swamp
    the pooled vector and the encoder learns very slowly. Coordinates enter
    as Fourier features; forces scaled by the 0.05 N contact threshold.

    An unloaded taxel's gated feature is exactly zero, so the shared MLP runs
    on the loaded taxels alone (about 2 % of a training batch's) and the
    pooling adds the zero the unloaded ones would give: the same pooled
    vector and gradients as running every taxel, up to the order of float
    sums, for a fraction of the work (docs/benchmarks.md, "Demo training step").
    """

    def __init__(self, hidden: tuple[int, ...], out_dim: int, frequencies: int):
        super().__init__()
        self.frequencies = frequencies
        self.point = mlp([3 + 6 * frequencies + 4, *hidden], last_activation=True)
        self.out = mlp([2 * hidden[-1], out_dim, out_dim])

    def forward(self, coords: torch.Tensor, forces: torch.Tensor) -> torch.Tensor:
        """coords (N, 3) normalised; forces (B, N, 3) in units of 0.05 N."""
        b = forces.shape[0]
        mag, gate = self._gate(forces)
        loaded = gate[..., 0] > 0  # (B, N)
        window, taxel = loaded.nonzero(as_tuple=True)
        x = torch.cat([fourier_features(coords, self.frequencies)[taxel], forces[window, taxel], mag[window, taxel]], dim=-1)
        h = self.point(x) * gate[window, taxel]  # (P, C): the loaded taxels' gated features
        width = h.shape[-1]
        # the max over a window's taxels: a window with any unloaded taxel has a 0 among them
        floor = torch.zeros(b, 1, dtype=h.dtype, device=h.device).masked_fill(loaded.all(dim=1, keepdim=True), float("-inf"))
        rows = window[:, None].expand(-1, width)
        top = floor.expand(b, width).scatter_reduce(0, rows, h, reduce="amax", include_self=True)
        total = h.new_zeros(b, width).index_add(0, window, h)
        pooled = torch.cat([top, total / (gate.sum(dim=1) + 1.0)], dim=-1)
        return self.out(pooled)

    @staticmethod
    def _gate(forces: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Each taxel's force magnitude and gate, (B, N, 1) each."""
        mag = forces.norm(dim=-1, keepdim=True)
        return mag, torch.tanh(mag / 0.4)  # 0.4 x 0.05 N = 0.02 N

    def forward_every_taxel(self, coords: torch.Tensor, forces: torch.Tensor) -> torch.Tensor:
        """The same encoder run on every taxel, loaded or not: the plain
        formulation :meth:`forward` must equal (tests/test_model.py) and is
        timed against (``python -m benchmarks train``)."""
        b, n, _ = forces.shape
        mag, gate = self._gate(forces)
        x = torch.cat([fourier_features(coords, self.frequencies).expand(b, n, -1), forces, mag], dim=-1)
        h = self.point(x) * gate
        pooled = torch.cat([h.max(dim=1).values, h.sum(dim=1) / (gate.sum(dim=1) + 1.0)], dim=-1)
        return self.out(pooled)


class TaxelDecoder(nn.Module):
    """D(z, x_i): one decoder shared by every taxel, conditioned on its coordinates.

    A low-rank form: an MLP of the taxel's coordinates (Fourier features)
    gives R basis values phi(x_i); an MLP of z gives an R x 3 coefficient
    matrix; f_i = phi(x_i) @ W(z). The basis can learn localised bumps and z
    weighs them, a multiplicative coupling that learns sparse, localised force
    maps far faster than an MLP on [z, x_i]. phi is computed once per pass.
    """

    def __init__(self, latent: int, hidden: int, rank: int, frequencies: int):
        super().__init__()
        self.frequencies, self.rank = frequencies, rank
        self.basis = mlp([3 + 6 * frequencies, hidden, hidden, rank])
        self.coefficients = mlp([latent, hidden, rank * 3])
        self._phi, self._phi_key = None, None

    def forward(self, z: torch.Tensor, coords: torch.Tensor) -> torch.Tensor:
        w = self.coefficients(z).view(-1, self.rank, 3)  # (B, R, 3)
        return torch.einsum("nr,brc->bnc", self.phi(coords), w)

    def phi(self, coords: torch.Tensor) -> torch.Tensor:
        """The basis values (N, R). They depend on the weights and the taxel
        coordinates alone, not on z, so inference (no gradients) computes them
        once and reuses them until a weight or the coordinates change (about
        a tenth of a window's prediction time otherwise); tensor versions
        count every in-place change, an optimiser step or a weight load too."""
        if torch.is_grad_enabled():
            return self.basis(fourier_features(coords, self.frequencies))
        key = (coords.data_ptr(), coords._version, coords.shape, *((p.data_ptr(), p._version) for p in self.basis.parameters()))
        if self._phi_key != key:
            self._phi = self.basis(fourier_features(coords, self.frequencies))
            self._phi_key = key
        return self._phi


@dataclass
class MTNetOutput:
    """What a training forward pass returns (forces in newtons)."""

    forces_visual: torch.Tensor  # (B, N, 3) decoded from q_v (or p_v when unaligned)
    contact_visual: torch.Tensor  # (B, S) logits
    forces_tactile: torch.Tensor | None  # (B, N, 3) decoded from q_t
    contact_tactile: torch.Tensor | None
    z_visual: torch.Tensor  # Z_v (B, D)
    z_tactile: torch.Tensor | None  # Z_t (B, D)
    prior: Gaussian  # p_v
    posterior_visual: Gaussian | None  # q_v
    posterior_tactile: Gaussian | None  # q_t
    posterior_momentum: Gaussian | None  # q̄_t (no gradient)
    proj_visual: torch.Tensor | None = None  # contrastive projections (B, P), unit norm
    proj_tactile: torch.Tensor | None = None
    forces_prior: torch.Tensor | None = None  # (B, N, 3) decoded from the mean of p_v (aligned training)
    contact_prior: torch.Tensor | None = None
    extra: dict = field(default_factory=dict)


class MTNet(nn.Module):
    def __init__(self, hand, config: MTNetConfig | None = None):
        super().__init__()
        cfg = config or MTNetConfig()
        self.config = cfg
        self.hand_identity = hand.identity()
        self.n_taxels, self.n_sensors = hand.n_taxels, hand.n_sensors
        coords, sensor = taxel_geometry(hand)
        self.register_buffer("taxel_coords", torch.from_numpy(coords), persistent=True)
        self.register_buffer("taxel_sensor", torch.from_numpy(sensor), persistent=True)
        d, latent = cfg.feature_dim, cfg.latent_dim

        self.frame_encoder = ResNetEncoder(cfg.channels, cfg.blocks_per_stage, spatial_channels=cfg.spatial_channels,
                                           map_top_down=cfg.touch_map_top_down, map_stride=cfg.touch_map_stride)
        # Per-sensor touch maps from the stride-8 (or 4) feature map: where in the
        # image each sensor is touched. Trained by the touch-map loss (dense
        # supervision: a CNN learns "an object presses this pad here" locally
        # far faster than from a global label); each map's maximum joins the
        # frame's features as that sensor's touch evidence.
        self.touch_head = nn.Conv2d(self.frame_encoder.map_channels, self.n_sensors, 1)
        # Optional closeness maps, read the same way: each map's maximum is how
        # near that sensor is to an object (1 at contact, 0 at 30 mm or more).
        # A graded target where the touch maps' is binary: an object parked a
        # few mm off a pad is "nearly", not just "not touching".
        self.proximity_head = nn.Conv2d(self.frame_encoder.map_channels, self.n_sensors, 1) if cfg.proximity_head else None
        c = self.frame_encoder.out_dim + self.n_sensors * (2 if cfg.proximity_head else 1)
        # temporal fusion: the K features in order plus the last frame's change
        self.temporal = mlp([(cfg.k + 1) * c, 2 * d, d])
        self.tactile_encoder = TactileEncoder(cfg.tactile_hidden, d, cfg.taxel_frequencies)
        self.prior_head = GaussianHead(d, latent, d)
        self.visual_posterior_head = GaussianHead(2 * d, latent, d)
        self.tactile_posterior_head = GaussianHead(d, latent, d)
        self.decoder = TaxelDecoder(latent, cfg.decoder_hidden, cfg.decoder_rank, cfg.taxel_frequencies)
        self.contact_head = mlp([latent, d, self.n_sensors])
        self.proj_visual = mlp([d, d, cfg.contrast_dim])
        self.proj_tactile = mlp([d, d, cfg.contrast_dim])
        # The momentum (EMA) tactile pathway: never trained by gradients.
        self.momentum_encoder = copy.deepcopy(self.tactile_encoder)
        self.momentum_head = copy.deepcopy(self.tactile_posterior_head)
        for p in list(self.momentum_encoder.parameters()) + list(self.momentum_head.parameters()):
            p.requires_grad_(False)
        self.register_buffer("pixel_mean", torch.tensor([0.45, 0.45, 0.45]).view(1, 3, 1, 1))
        self.register_buffer("pixel_std", torch.tensor([0.25, 0.25, 0.25]).view(1, 3, 1, 1))

    # ------------------------------------------------------------ pathways
    def encode_frames(self, frames: torch.Tensor, touch: bool = False):
        """(B, 3, H, W) uint8 or float in [0, 1] -> per-frame features (B, C);
        with ``touch`` also the per-sensor touch-map logits (B, S, H/s, W/s),
        s the config's ``touch_map_stride``.

        The features end with the closeness maps' maxima (with a proximity
        head) and then the touch maps' maxima, S each."""
        if frames.dtype == torch.uint8:
            frames = frames.float() / 255.0
        x = (frames - self.pixel_mean) / self.pixel_std
        feats, fmap = self.frame_encoder(x, with_map=True)
        maps = self.touch_head(fmap)  # (B, S, H/8, W/8) logits
        parts = [feats]
        if self.proximity_head is not None:
            parts.append(self.proximity_head(fmap).amax(dim=(2, 3)))
        feats = torch.cat([*parts, maps.amax(dim=(2, 3))], dim=1)
        return (feats, maps) if touch else feats

    def touch_evidence(self, features: torch.Tensor) -> torch.Tensor:
        """Per-frame features (..., C) -> the per-sensor touch evidence (..., S):
        the touch maps' maximum logits, which :meth:`encode_frames` appends last."""
        return features[..., -self.n_sensors :]

    def proximity(self, features: torch.Tensor) -> torch.Tensor:
        """Per-frame features (..., C) -> the per-sensor closeness logits (..., S)
        of the proximity head (sigmoid: 1 at contact, 0 at 30 mm or more)."""
        if self.proximity_head is None:
            raise ValueError("this model has no proximity head (MTNetConfig.proximity_head)")
        s = self.n_sensors
        return features[..., -2 * s : -s]

    def fuse(self, features: torch.Tensor) -> torch.Tensor:
        """(B, K, C) per-frame features, oldest first -> Z_v (B, D)."""
        delta = features[:, -1] - features[:, -2] if features.shape[1] > 1 else torch.zeros_like(features[:, -1])
        return self.temporal(torch.cat([features.flatten(1), delta], dim=1))

    def visual(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, K, 3, H, W) -> Z_v (B, D)."""
        b, k = frames.shape[:2]
        if k != self.config.k:
            raise ValueError(f"expected windows of {self.config.k} frames, got {k}")
        feats = self.encode_frames(frames.flatten(0, 1)).view(b, k, -1)
        return self.fuse(feats)

    def tactile(self, forces: torch.Tensor, momentum: bool = False) -> torch.Tensor:
        encoder = self.momentum_encoder if momentum else self.tactile_encoder
        return encoder(self.taxel_coords, forces / CONTACT_THRESHOLD)

    def decode(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """z (B, L) -> forces (B, N, 3) newtons, contact logits (B, S).

        The taxel output is scaled by its sensor's contact probability. The
        force losses do not reach the contact head through this product
        (the probability is detached): their gradients are far larger than
        the BCE's and would otherwise set the contact probabilities, which
        then stay at the base rate while the decoder absorbs the scale."""
        logits = self.contact_head(z)
        prob = torch.sigmoid(logits).detach()[:, self.taxel_sensor]  # (B, N)
        forces = self.decoder(z, self.taxel_coords) * prob[..., None]
        return forces * self.config.force_scale, logits

    # ------------------------------------------------------------ passes
    def forward(self, frames: torch.Tensor, forces: torch.Tensor | None = None, unaligned: bool = False) -> MTNetOutput:
        """Training pass when ``forces`` (the tactile target) is given;
        otherwise the inference pass (mean of the visual prior)."""
        return self.forward_features(self.visual(frames), forces, unaligned)

    def forward_features(self, z_v: torch.Tensor, forces: torch.Tensor | None = None, unaligned: bool = False) -> MTNetOutput:
        """:meth:`forward` from visual features Z_v (B, D) already computed."""
        prior = self.prior_head(z_v)
        if forces is None:
            f, c = self.decode(prior.mean)
            return MTNetOutput(f, c, None, None, z_v, None, prior, None, None, None)
        z_t = self.tactile(forces)
        q_t = self.tactile_posterior_head(z_t)
        with torch.no_grad():
            q_bar = self.momentum_head(self.tactile(forces, momentum=True))
        if unaligned:  # the visual path decodes from the prior itself
            q_v = None
            f_v, c_v = self.decode(self._latent(prior))
        else:
            q_v = self.visual_posterior_head(torch.cat([z_v, z_t], dim=1))
            f_v, c_v = self.decode(self._latent(q_v))
        # The inference path, decoded too: its reconstruction joins the
        # visual path's (the hybrid objective of Sohn et al. 2015), so the
        # prior is trained on what it will be asked at test time.
        f_p, c_p = (None, None) if unaligned else self.decode(prior.mean)
        f_t, c_t = self.decode(self._latent(q_t))
        return MTNetOutput(
            forces_visual=f_v,
            contact_visual=c_v,
            forces_tactile=f_t,
            contact_tactile=c_t,
            z_visual=z_v,
            z_tactile=z_t,
            prior=prior,
            posterior_visual=q_v,
            posterior_tactile=q_t,
            posterior_momentum=q_bar.detach(),
            proj_visual=F.normalize(self.proj_visual(z_v), dim=-1),
            proj_tactile=F.normalize(self.proj_tactile(z_t), dim=-1),
            forces_prior=f_p,
            contact_prior=c_p,
        )

    def _latent(self, g: Gaussian) -> torch.Tensor:
        """What a training pass decodes of a latent: a sample (or, with
        ``decode_samples`` off, the mean); outside training always the mean."""
        return g.sample() if self.training and self.config.decode_samples else g.mean

    @torch.no_grad()
    def predict(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Inference: (B, K, 3, H, W) -> forces (B, N, 3) newtons, contact probabilities (B, S)."""
        out = self.forward(frames)
        return out.forces_visual, torch.sigmoid(out.contact_visual)

    @torch.no_grad()
    def update_momentum(self) -> None:
        """EMA step of the momentum tactile pathway (after each optimiser step)."""
        m = self.config.ema_momentum
        for online, ema in ((self.tactile_encoder, self.momentum_encoder), (self.tactile_posterior_head, self.momentum_head)):
            for p, q in zip(online.parameters(), ema.parameters()):
                q.mul_(m).add_(p.detach(), alpha=1 - m)
            for b, c in zip(online.buffers(), ema.buffers()):
                c.copy_(b)
