"""The model registry: `giga`, `vgiga`, `vgiga-cvae` (pure PyTorch).

A model exposes `encode` (TSDF -> feature planes), `loss` (one training batch ->
scalar loss and logged terms), `eval_quality` (validation accuracy inputs) and
`sample_grasps` (per-centre features -> n grasp samples). The trainer and the inference
pipeline only use these, so adding a model is one class plus `@register` and its config
class (a `vgiga.config.ModelConfig` subclass, in `MODEL_CONFIGS` under the same name).

Batches (see `vgiga.dataset`): `tsdf` (B, 40, 40, 40) wire encoding; `pos` (B, 3) grasp
centre, normalised coords; `label` (B,) 0/1; `rotations` (B, 2, 4) [q, flip_z(q)];
`width` (B,) metres / 0.30 (grid-edge units); `occ_points` (B, M, 3) normalised,
`occ_labels` (B, M); multi-label: `yaw_rotations` (B, K, 2, 4), `yaw_success` (B, K),
`yaw_width` (B, K).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import torch
import torch.nn.functional as F  # noqa: N812 (the PyTorch idiom)
from torch import nn

from vgiga.config import (
    MODEL_CONFIGS,
    ConfigError,
    GigaConfig,
    LatentModelConfig,
    ModelConfig,
    VgigaConfig,
    VgigaCvaeConfig,
)
from vgiga.networks import LocalDecoder, TriPlaneEncoder, sample_planes
from vgiga.rotations import rotation_loss, symmetric_rotation_features
from vgiga_proto import grid

GRASP_KEYS = ("pos", "label", "rotations", "width", "yaw_rotations", "yaw_success",
              "yaw_width")
LOGVAR_RANGE = (-10.0, 6.0)  # keeps exp(logvar) finite early in training
# Samples per block of the factored sampling: small enough that a block's activations
# (~6 x rows x hidden floats, 12 MiB) stay in the L3 cache and that `cancelled` is asked
# every few milliseconds, large enough that the ~30 small ops per block are not dominated
# by their fixed cost (on the Zen 3 VM: 8192 vs 4096 12-19 % faster, 16384 vs 8192 another
# 4-9 % for both cvae shapes, `benchmarks/bench_decode_stages.py --chunk-rows 8192 16384`).
CHUNK_ROWS = 16384


class UnknownModelError(KeyError):
    """A model name that is not in the registry."""

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass
class LossOutput:
    loss: torch.Tensor  # scalar
    terms: dict[str, float]  # logged loss terms (detached)
    quality: torch.Tensor  # (B, S) predicted success probabilities ...
    target: torch.Tensor  # (B, S) ... and their 0/1 labels, for train accuracy
    planes: torch.Tensor | None = None  # the batch's feature planes (for distillation)


@dataclass
class GraspSamples:
    quality: torch.Tensor  # (N, S) success probability
    rotation: torch.Tensor  # (N, S, 4) unit quaternions (x, y, z, w), grid frame
    width: torch.Tensor | None  # (N, S) grid-edge units (metres / (R * voxel size))


MODELS: dict[str, type[GraspModel]] = {}

# Model-card text shared by every model (the encoder and the frame convention).
ENCODER_NOTES = (
    "Encoder: conv_in 3x3x3 (1 -> 32, ReLU), a mean over the collapsed axis per plane "
    "(xz, xy, yz; equal to GIGA's scatter-mean for a 40^3 grid) and GIGA's 2D U-Net. One "
    "U-Net serves all three planes by default (shared_unet = true), as in GIGA's "
    "code, which produced its published numbers; the paper/project page describe three. "
    "Shared weights also let the three planes run as one batched convolution, which is "
    "what the CPU latency target needs; shared_unet = false builds three.",
    "One voxel convention everywhere (voxel centre (i + 0.5) v; grid_sample with "
    "align_corners = False), for the encoder, training queries and inference queries; "
    "GIGA mixes three that differ by up to a voxel (docs/model_core.md).",
)


def shape_departures(cfg: ModelConfig) -> list[str]:
    """Model-card lines for shapes that differ from GIGA's (docs/model_core.md) and the paper's
    defaults, which the registered defaults follow."""
    base = type(cfg)()
    out = []
    if cfg.unet_start_filters != base.unet_start_filters:
        out.append(f"U-Net start filters {cfg.unet_start_filters} (GIGA: "
                   f"{base.unet_start_filters}): a narrower encoder, for the CPU latency "
                   "target (docs/model_core.md, 'Speed').")
    if cfg.n_blocks != base.n_blocks:
        out.append(f"Decoders of {cfg.n_blocks} residual blocks (GIGA: {base.n_blocks}).")
    if not isinstance(cfg, LatentModelConfig) or not isinstance(base, LatentModelConfig):
        return out
    if cfg.latent_dim != base.latent_dim:
        out.append(f"Latent size {cfg.latent_dim} (paper default: {base.latent_dim}).")
    if cfg.latent_block > 0:
        out.append(f"z enters the grasp decoder before block {cfg.latent_block + 1} of "
                   f"{cfg.n_blocks} (the paper gives no layer shapes): the blocks before it "
                   "see the centre and its features only, and inference computes them once "
                   "per centre instead of once per sample.")
    return out


def register(cls: type[GraspModel]) -> type[GraspModel]:
    """Add a model class; its config class is `MODEL_CONFIGS[cls.registry_name]`."""
    if MODEL_CONFIGS.get(cls.registry_name) is not cls.config_class:
        raise TypeError(f"{cls.__name__}: vgiga.config.MODEL_CONFIGS[{cls.registry_name!r}] "
                        f"must be its config_class {cls.config_class.__name__}")
    MODELS[cls.registry_name] = cls
    return cls


def known_models() -> list[str]:
    return sorted(MODELS)


def model_class(name: str) -> type[GraspModel]:
    try:
        return MODELS[name]
    except KeyError:
        raise UnknownModelError(
            f"unknown model {name!r}; known models: {', '.join(known_models())}"
        ) from None


def default_config(name: str, **overrides: object) -> ModelConfig:
    """The registered model's default config (with `overrides`)."""
    cls = model_class(name).config_class
    try:
        return dataclasses.replace(cls(), **overrides)
    except TypeError as exc:
        known = sorted(f.name for f in dataclasses.fields(cls))
        raise ConfigError(f"{cls.__name__}: {exc}; known keys are {known}") from None


def build_model(cfg: ModelConfig) -> GraspModel:
    return model_class(cfg.name)(cfg)


def occupancy_bce(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    return F.binary_cross_entropy_with_logits(logits, labels.float(), reduction="none").mean(-1)


def width_sq_error(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Squared width error in voxel units (GIGA's loss), widths in grid-edge units."""
    return (grid.RESOLUTION * (pred - target)) ** 2


def kl_standard(mu: torch.Tensor, logvar: torch.Tensor) -> torch.Tensor:
    """Closed-form KL(N(mu, diag exp(logvar)) || N(0, I)), summed over the last dim."""
    return 0.5 * (mu.square() + logvar.exp() - 1.0 - logvar).sum(-1)


def kl_gaussians(mu_q, logvar_q, mu_p, logvar_p) -> torch.Tensor:
    """Closed-form KL(N_q || N_p) of diagonal Gaussians, summed over the last dim."""
    return 0.5 * (
        logvar_p - logvar_q + (logvar_q.exp() + (mu_q - mu_p).square()) / logvar_p.exp() - 1.0
    ).sum(-1)


class GraspModel(nn.Module):
    """Shared part: the tri-plane encoder and the occupancy decoder (model_core.md)."""

    registry_name: ClassVar[str]
    stochastic: ClassVar[bool]
    multi_label: ClassVar[bool] = False  # trains on every yaw's outcome
    config_class: ClassVar[type[ModelConfig]]
    # Model-card text: where this model departs from the paper / GIGA, and why.
    departures: ClassVar[tuple[str, ...]] = ()
    val_acc_definition: ClassVar[str] = ""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = TriPlaneEncoder(cfg.c_dim, cfg.unet_depth, cfg.unet_start_filters,
                                       cfg.shared_unet)
        self.feat_dim = 3 * cfg.c_dim
        self.occ_decoder = self._decoder(1)

    @property
    def predicts_width(self) -> bool:
        return self.cfg.predict_width

    def _decoder(self, out_dim: int, z_dim: int = 0, z_block: int = 0) -> LocalDecoder:
        return LocalDecoder(self.feat_dim, self.cfg.hidden, self.cfg.n_blocks, out_dim, z_dim,
                            z_block)

    def encode(self, tsdf: torch.Tensor) -> torch.Tensor:
        """(B, R, R, R) wire-encoded TSDF -> planes (3, B, C, R, R)."""
        return self.encoder(tsdf)

    def occupancy_logits(self, planes: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """Occupancy logits (B, M) at normalised points (B, M, 3)."""
        return self.occ_decoder(points, sample_planes(planes, points)).squeeze(-1)

    def _rows(self, batch: dict[str, torch.Tensor], with_occ: bool = True):
        """Encode the batch and flatten its grasps to rows: (per-grasp tensors (R, ...),
        plane features (R, F), occupancy loss of each row's item (R,) or None, the feature
        planes).

        An item holds one grasp (`pos` (B, 3)) or G grasps of one scene (`pos` (B, G, 3),
        every per-grasp tensor with the same extra dim), so that one encoder pass serves G
        grasps; the occupancy loss of an item is repeated over its G rows, so the mean over
        rows weighs it as with one grasp per item."""
        planes = self.encode(batch["tsdf"])
        grouped = batch["pos"].dim() == 3
        g = batch["pos"].shape[1] if grouped else 1
        rows = {}
        for key in GRASP_KEYS:
            if key in batch:
                v = batch[key] if grouped else batch[key].unsqueeze(1)
                rows[key] = v.reshape(-1, *v.shape[2:])
        pos = batch["pos"] if grouped else batch["pos"].unsqueeze(1)
        feats = sample_planes(planes, pos).reshape(-1, self.feat_dim)
        occ = None
        if with_occ:
            occ = occupancy_bce(self.occupancy_logits(planes, batch["occ_points"]),
                                batch["occ_labels"]).repeat_interleave(g)
        return rows, feats, occ, planes

    def loss(self, batch: dict[str, torch.Tensor], gen: torch.Generator | None) -> LossOutput:
        raise NotImplementedError

    def eval_quality(self, batch: dict[str, torch.Tensor],
                     gen: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
        """Validation accuracy inputs: predicted probabilities (B, S) and labels (B, S)."""
        raise NotImplementedError

    def sample_grasps(self, points: torch.Tensor, feats: torch.Tensor, num_samples: int,
                      temperature: float, gen: torch.Generator | None,
                      factored: bool = True, eps: torch.Tensor | None = None,
                      between_blocks: Callable[[], None] | None = None) -> GraspSamples:
        """Grasps at centres `points` (N, 3) (normalised) with plane features (N, 3C).

        The latent noise is `eps` (N, num_samples, latent) when given (the inference
        pipeline draws it in parallel streams), else drawn from `gen`. `factored`
        evaluates the latent-independent decoder terms once per centre;
        `factored=False` is the straightforward computation (same result).
        `between_blocks()` is called between the factored path's blocks of samples (it
        may raise to stop the computation)."""
        raise NotImplementedError


def _item(t: torch.Tensor) -> float:
    return float(t.detach())


def _noise(shape: tuple[int, ...], gen: torch.Generator | None, like: torch.Tensor):
    return torch.randn(shape, generator=gen, dtype=like.dtype, device=like.device)


PRIOR_MATCH_DEG = 15.0  # half the 30-degree spacing of the tried yaws


def nearest_yaw_labels(rot: torch.Tensor, yaw_rot: torch.Tensor, success: torch.Tensor,
                       max_deg: float) -> torch.Tensor:
    """Outcome labels (R, S) for sampled rotations `rot` (R, S, 4): the outcome
    (`success` (R, K)) of the tried yaw nearest to each sample among `yaw_rot`
    (R, K, 2, 4, each yaw and its gripper flip), 0 when none is within `max_deg` degrees
    (rotation angle, invariant to quaternion sign and flip)."""
    dots = (rot[:, :, None, None, :] * yaw_rot[:, None]).sum(-1).abs()  # (R, S, K, 2)
    best, k = dots.amax(-1).max(-1)
    hit = best >= math.cos(math.radians(max_deg) / 2.0)
    return success.gather(1, k) * hit


def _split_stats(stats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    mu, logvar = stats.chunk(2, dim=-1)
    return mu, logvar.clamp(*LOGVAR_RANGE)


@register
class Giga(GraspModel):
    """Deterministic GIGA (docs/model_core.md): quality, rotation, width and occupancy decoders."""

    registry_name = "giga"
    stochastic = False
    config_class = GigaConfig
    departures = (
        "Width is predicted (GIGA's width head), in units of the 40-voxel grid edge.",
    )
    val_acc_definition = "accuracy of round(q) at the labelled centre vs the label (GIGA)."

    def __init__(self, cfg: GigaConfig) -> None:
        super().__init__(cfg)
        self.qual_decoder = self._decoder(1)
        self.rot_decoder = self._decoder(4)
        self.width_decoder = self._decoder(1) if cfg.predict_width else None

    def _heads(self, p, c):
        q = self.qual_decoder(p, c).squeeze(-1)
        r = F.normalize(self.rot_decoder(p, c), dim=-1)
        w = self.width_decoder(p, c).squeeze(-1) if self.width_decoder is not None else None
        return q, r, w

    def loss(self, batch, gen):
        b, feats, occ, planes = self._rows(batch)
        q_logit, rot, width = self._heads(b["pos"], feats)
        y = b["label"].float()
        l_qual = F.binary_cross_entropy_with_logits(q_logit, y, reduction="none")
        l_rot = rotation_loss(rot, b["rotations"])
        grasp = l_rot
        terms = {}
        if width is not None:
            l_width = width_sq_error(width, b["width"])
            grasp = grasp + self.cfg.width_weight * l_width
            terms["loss_width"] = _item((y * l_width).sum() / y.sum().clamp(min=1))
        loss = (l_qual + y * grasp + self.cfg.occ_weight * occ).mean()
        terms.update(loss_all=_item(loss), loss_qual=_item(l_qual.mean()),
                     loss_rot=_item((y * l_rot).sum() / y.sum().clamp(min=1)),
                     loss_occ=_item(occ.mean()))
        return LossOutput(loss, terms, torch.sigmoid(q_logit.detach()).unsqueeze(1),
                          y.unsqueeze(1), planes)

    def eval_quality(self, batch, gen):
        b, feats, _, _ = self._rows(batch, with_occ=False)
        q = torch.sigmoid(self.qual_decoder(b["pos"], feats).squeeze(-1))
        return q.unsqueeze(1), b["label"].float().unsqueeze(1)

    def sample_grasps(self, points, feats, num_samples, temperature, gen, factored=True,
                      eps=None, between_blocks=None):
        q, r, w = self._heads(points, feats)  # one pass over the centres: nothing to stop
        return GraspSamples(torch.sigmoid(q).unsqueeze(1), r.unsqueeze(1),
                            None if w is None else w.unsqueeze(1))


class _LatentGrasp(GraspModel):
    """Shared by the VAE models: the decoder (z + local features) -> quality, rotation
    (+ width), and the batched, factored sampling used at inference."""

    stochastic = True
    cfg: LatentModelConfig

    def __init__(self, cfg: LatentModelConfig) -> None:
        super().__init__(cfg)
        self.out_dim = 5 + int(cfg.predict_width)
        self.grasp_decoder = self._decoder(self.out_dim, z_dim=cfg.latent_dim,
                                           z_block=cfg.latent_block)

    def _split_out(self, out: torch.Tensor):
        q = out[..., 0]
        r = F.normalize(out[..., 1:5], dim=-1)
        w = out[..., 5] if self.cfg.predict_width else None
        return q, r, w

    def _decode(self, p: torch.Tensor, c: torch.Tensor, z: torch.Tensor):
        """p (B, 3), c (B, F), z (B, S, L) -> heads of shape (B, S) / (B, S, 4)."""
        s = z.shape[1]
        out = self.grasp_decoder(p.unsqueeze(1).expand(-1, s, -1),
                                 c.unsqueeze(1).expand(-1, s, -1), z)
        return self._split_out(out)

    def _sampling_stats(self, points, feats) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance (N, L) of z at inference."""
        raise NotImplementedError

    def sample_grasps(self, points, feats, num_samples, temperature, gen, factored=True,
                      eps=None, between_blocks=None):
        n = points.shape[0]
        if eps is None:
            eps = _noise((n, num_samples, self.cfg.latent_dim), gen, feats)
        if not factored:
            mu, logvar = self._sampling_stats(points, feats)
            z = mu.unsqueeze(1) + (temperature * torch.exp(0.5 * logvar)).unsqueeze(1) * eps
            q, r, w = self._decode(points, feats, z)
            return GraspSamples(torch.sigmoid(q), r, w)
        # Everything that does not depend on the sample is computed once per centre, for
        # all centres at once: the latent statistics, the decoder's feature projections,
        # and fc_z(mu) (fc_z is linear, so fc_z(mu + s * eps) = fc_z(mu) + fc_z(s * eps)).
        mu, logvar = self._sampling_stats(points, feats)
        scale = temperature * torch.exp(0.5 * logvar)  # (N, L)
        proj = self.grasp_decoder.project(points, feats, z_mean=mu)
        out = torch.empty(n, num_samples, self.out_dim, dtype=feats.dtype, device=feats.device)
        # Centre chunks keep each block's activations in cache (CHUNK_ROWS); the noise is drawn
        # once above, so the result does not depend on the chunk size.
        chunk = max(64, CHUNK_ROWS // num_samples)
        for a in range(0, n, chunk):
            if between_blocks is not None:
                between_blocks()
            b = min(n, a + chunk)
            self.grasp_decoder.run_projected(proj[:, a:b], eps[a:b], scale[a:b], out=out[a:b])
        q, r, w = self._split_out(out)
        return GraspSamples(torch.sigmoid(q), r, w)


@register
class VGiga(_LatentGrasp):
    """Variational GIGA as the paper describes it: encoder (centre + local features) ->
    mu, sigma; z = mu + sigma * eps; decoder (z + local features) -> quality, rotation.
    n samples per centre in training with the affordance losses averaged over them, the
    occupancy loss, and w * the closed-form KL to N(0, I)."""

    registry_name = "vgiga"
    config_class = VgigaConfig
    departures = (
        "Rotation output is a 4-d unit quaternion (x, y, z, w) trained with GIGA's "
        "flip-symmetric loss; the paper says 3-d, which no rotation parameterisation that "
        "GIGA's loss accepts has.",
        "The KL term is the closed-form KL(N(mu, sigma^2) || N(0, I)) summed over the latent "
        "dims; the paper names torch.nn.functional.kl_div, which computes a different "
        "quantity (a KL between two given discrete distributions).",
        "Width is not predicted (as the paper): grasps carry width None.",
        "The latent encoder and the decoder are ConvONet local decoders (hidden 32, 5 blocks) "
        "with 2*latent and 5 outputs; z enters the decoder through a linear layer added to "
        "the point embedding (the paper gives no layer shapes).",
    )
    val_acc_definition = (
        "accuracy of round(q) of each of the n generated grasps at the labelled centre vs "
        "the label, averaged over the samples (the paper's 'average validation quality of "
        "generated grasps', Fig. 3/4)."
    )

    def __init__(self, cfg: VgigaConfig) -> None:
        super().__init__(cfg)
        self.latent_encoder = self._decoder(2 * cfg.latent_dim)

    def _sampling_stats(self, points, feats):
        return _split_stats(self.latent_encoder(points, feats))

    def _forward_samples(self, pos, feats, num_samples, gen):
        mu, logvar = self._sampling_stats(pos, feats)
        eps = _noise((pos.shape[0], num_samples, self.cfg.latent_dim), gen, feats)
        z = mu.unsqueeze(1) + torch.exp(0.5 * logvar).unsqueeze(1) * eps
        return mu, logvar, self._decode(pos, feats, z)

    def loss(self, batch, gen):
        b, feats, occ, planes = self._rows(batch)
        s = self.cfg.train_samples
        mu, logvar, (q_logit, rot, width) = self._forward_samples(b["pos"], feats, s, gen)
        y = b["label"].float()
        l_qual = F.binary_cross_entropy_with_logits(q_logit, y.unsqueeze(1).expand(-1, s),
                                                    reduction="none").mean(1)
        l_rot = rotation_loss(rot, b["rotations"].unsqueeze(1)).mean(1)
        grasp = l_rot
        terms = {}
        if width is not None:
            l_width = width_sq_error(width, b["width"].unsqueeze(1)).mean(1)
            grasp = grasp + self.cfg.width_weight * l_width
            terms["loss_width"] = _item((y * l_width).sum() / y.sum().clamp(min=1))
        kl = kl_standard(mu, logvar)
        loss = (l_qual + y * grasp + self.cfg.occ_weight * occ + self.cfg.kl_weight * kl).mean()
        terms.update(loss_all=_item(loss), loss_qual=_item(l_qual.mean()),
                     loss_rot=_item((y * l_rot).sum() / y.sum().clamp(min=1)),
                     loss_occ=_item(occ.mean()), loss_kl=_item(kl.mean()))
        return LossOutput(loss, terms, torch.sigmoid(q_logit.detach()),
                          y.unsqueeze(1).expand(-1, s), planes)

    def eval_quality(self, batch, gen):
        b, feats, _, _ = self._rows(batch, with_occ=False)
        s = self.cfg.train_samples
        _, _, (q_logit, _, _) = self._forward_samples(b["pos"], feats, s, gen)
        return torch.sigmoid(q_logit), b["label"].float().unsqueeze(1).expand(-1, s)


@register
class VGigaCvae(_LatentGrasp):
    """Conditional VAE on the multi-label yaw data (beyond the paper).

    Training: for every tried yaw k of a grasp point, the posterior encoder sees the
    centre, its local features and the yaw's rotation (as sign- and flip-invariant
    features) -> q(z | c, r_k); the decoder reconstructs r_k, predicts that yaw's outcome
    (quality) and, on successes, its width. KL to the prior: N(0, I) (`prior="standard"`)
    or a learned conditional prior p(z | c) (`prior="learned"`). Inference samples the
    prior only, so the samples at one centre spread over the rotation modes it learned.
    """

    registry_name = "vgiga-cvae"
    multi_label = True
    # w = 0.01, not the paper's 0.1: at 0.1 the posterior collapsed in our runs (KL 0.03
    # nats, z unused, rotation loss stuck at the yaw average); at 0.01 z carries the yaw
    # (KL ~3-4 nats, rotation loss 0.11 vs 0.17 at the same budget); docs/model_core.md
    config_class = VgigaCvaeConfig  # kl_weight 0.01 there
    departures = (
        "Beyond the paper: trained on every tried yaw of a grasp point (the multi-label "
        "data the paper names as future work); the training encoder also sees the yaw's "
        "rotation, as features invariant to quaternion sign and the gripper flip.",
        "Rotation is a 4-d unit quaternion and the KL term the closed-form Gaussian KL (see "
        "vgiga).",
        "Width is predicted per sample (each yaw has its measured width).",
        "KL weight 0.01 (the paper's 0.1 is for vgiga): at 0.1 the posterior collapsed on "
        "the yaw data (z unused); see docs/model_core.md for the measurement.",
        "Prior samples (what inference returns) are trained too, prior_quality_samples per "
        "grasp point: where some yaw succeeded, each sample's rotation is pulled to its "
        "nearest successful yaw, and each sample's quality is trained against the outcome "
        "of the tried yaw it lands on (within 15 deg; off every tried yaw = failure).",
    )
    val_acc_definition = (
        "accuracy of round(max quality over n prior samples) vs the label 'some yaw "
        "succeeded' (samples that land on a failing yaw are meant to score low)."
    )

    def __init__(self, cfg: VgigaCvaeConfig) -> None:
        super().__init__(cfg)
        self.posterior_encoder = self._decoder(2 * cfg.latent_dim, z_dim=9)
        self.prior_encoder = (self._decoder(2 * cfg.latent_dim)
                              if cfg.prior == "learned" else None)

    def _sampling_stats(self, points, feats):
        if self.prior_encoder is None:
            zeros = feats.new_zeros(points.shape[0], self.cfg.latent_dim)
            return zeros, zeros
        return _split_stats(self.prior_encoder(points, feats))

    def loss(self, batch, gen):
        b, feats, occ, planes = self._rows(batch)
        pos = b["pos"]
        yaw_rot = b["yaw_rotations"]  # (R, K, 2, 4)
        success = b["yaw_success"].float()  # (R, K)
        k = yaw_rot.shape[1]
        p_k = pos.unsqueeze(1).expand(-1, k, -1)
        c_k = feats.unsqueeze(1).expand(-1, k, -1)
        mu_q, logvar_q = _split_stats(
            self.posterior_encoder(p_k, c_k, symmetric_rotation_features(yaw_rot[:, :, 0]))
        )
        eps = _noise(mu_q.shape, gen, feats)
        z = mu_q + torch.exp(0.5 * logvar_q) * eps
        q_logit, rot, width = self._split_out(self.grasp_decoder(p_k, c_k, z))
        l_qual = F.binary_cross_entropy_with_logits(q_logit, success, reduction="none").mean(1)
        l_rot = rotation_loss(rot, yaw_rot).mean(1)
        loss_b = l_qual + l_rot + self.cfg.occ_weight * occ
        terms = {}
        if width is not None:
            l_width = width_sq_error(width, b["yaw_width"])
            n_pos = success.sum().clamp(min=1)
            loss_b = loss_b + self.cfg.width_weight * (success * l_width).sum(1) / k
            terms["loss_width"] = _item((success * l_width).sum() / n_pos)
        if self.prior_encoder is None:
            kl = kl_standard(mu_q, logvar_q).mean(1)
        else:
            mu_p, logvar_p = _split_stats(self.prior_encoder(pos, feats))
            kl = kl_gaussians(mu_q, logvar_q, mu_p.unsqueeze(1), logvar_p.unsqueeze(1)).mean(1)
        if self.cfg.prior_quality_samples > 0:
            l_prior = self._prior_sample_loss(pos, feats, yaw_rot, success, gen)
            loss_b = loss_b + l_prior
            terms["loss_qual_prior"] = _item(l_prior.mean())
        loss = (loss_b + self.cfg.kl_weight * kl).mean()
        terms.update(loss_all=_item(loss), loss_qual=_item(l_qual.mean()),
                     loss_rot=_item(l_rot.mean()), loss_occ=_item(occ.mean()),
                     loss_kl=_item(kl.mean()))
        return LossOutput(loss, terms, torch.sigmoid(q_logit.detach()), success, planes)

    def _prior_sample_loss(self, pos, feats, yaw_rot, success, gen) -> torch.Tensor:
        """Losses (R,) on prior samples -- what inference returns.

        The posterior terms above never decode a prior sample, and in our runs prior
        samples landed a median 74 deg from every tried yaw, so their quality (correctly)
        stayed near 0 and the model returned almost no grasp. Two terms fix what inference
        sees: (1) at a point where some yaw succeeded, each prior sample's rotation is
        pulled to its nearest successful yaw (the flip-symmetric rotation loss, min over
        successful yaws: every sample lands on some good mode, and samples that start near
        different modes stay on different ones); (2) each sample's quality is trained
        against the outcome of the tried yaw its rotation lands on (within 15 deg, half
        the yaw spacing; off every tried yaw = failure: untested is not trusted), from the
        detached rotation."""
        s = self.cfg.prior_quality_samples
        mu, logvar = self._sampling_stats(pos, feats)
        eps = _noise((pos.shape[0], s, self.cfg.latent_dim), gen, feats)
        z = mu.unsqueeze(1) + torch.exp(0.5 * logvar).unsqueeze(1) * eps
        q_logit, rot, _ = self._decode(pos, feats, z)
        label = nearest_yaw_labels(rot.detach(), yaw_rot, success, PRIOR_MATCH_DEG)
        l_qual = F.binary_cross_entropy_with_logits(q_logit, label, reduction="none").mean(1)
        # (R, S, K): rotation loss of every sample against every tried yaw
        l_rot_k = rotation_loss(rot.unsqueeze(2), yaw_rot.unsqueeze(1))
        nearest = l_rot_k.masked_fill(success.unsqueeze(1) < 0.5, float("inf")).amin(2)
        has_success = (success.amax(1) > 0.5).unsqueeze(1)  # (R, 1)
        l_rot = torch.where(has_success, nearest, torch.zeros_like(nearest)).mean(1)
        return l_qual + l_rot

    def eval_quality(self, batch, gen):
        """Point-level: the best of n prior samples vs 'some yaw succeeded' (the label)."""
        b, feats, _, _ = self._rows(batch, with_occ=False)
        out = self.sample_grasps(b["pos"], feats, self.cfg.train_samples, 1.0, gen,
                                 factored=False)
        return out.quality.max(dim=1, keepdim=True).values, b["label"].float().unsqueeze(1)
