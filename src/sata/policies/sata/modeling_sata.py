"""The SaTA policy: ACT whose encoder also reads one spatially-anchored token per tactile sensor.

Paper: "Overview" and "Policy Architecture and Training". Align (forward kinematics of observation.state
inside the policy) -> encode (a shared CNN per tactile image, Fourier features of its pose) -> fuse (FiLM, or
concatenation, or nothing for the baselines) -> act (ACT: cVAE encoder over [CLS, state, action chunk], a
transformer encoder over [latent, state, camera tokens, tactile tokens], a decoder with ``chunk_size`` learned
queries). The transformer layers are LeRobot's ACT layers (``lerobot.policies.act.modeling_act``).
"""

from __future__ import annotations

import copy
import functools
import math
from collections import deque
from itertools import chain

import torch
import torch.nn.functional as F
import torchvision
from lerobot.policies.act.modeling_act import (
    ACTDecoder,
    ACTEncoder,
    ACTSinusoidalPositionEmbedding2d,
    ACTTemporalEnsembler,
    create_sinusoidal_pos_embedding,
)
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import ACTION, OBS_ENV_STATE, OBS_STATE
from torch import Tensor, nn
from torchvision.models._utils import IntermediateLayerGetter
from torchvision.ops.misc import FrozenBatchNorm2d

from sata.kinematics import SensorKinematics, pose_feature_dim, pose_features
from sata.nn import FiLM, FourierPoseEncoding
from sata.nn.fast_dropout import use_fast_dropout
from sata.policies.sata.configuration_sata import SataConfig
from sata.robot import bimanual_urdf_path, hand_urdf_path, robot_names
from sata.utils.malloc import tune_glibc_malloc

# --------------------------------------------------------------------------------------------------
# The hand


def resolve_urdf(urdf: str) -> str:
    """'sata:right' / 'sata:left' / 'sata:bimanual' -> the packaged file; anything else is a path."""
    packaged = {"sata:right": hand_urdf_path("right"), "sata:left": hand_urdf_path("left"),
                "sata:bimanual": bimanual_urdf_path()}  # fmt: skip
    if urdf.startswith("sata:") and urdf not in packaged:
        raise ValueError(f"unknown packaged URDF {urdf!r}; known: {', '.join(packaged)}")
    return str(packaged.get(urdf, urdf))


def default_joint_names(config: SataConfig) -> list[str]:
    if config.joint_names:
        return list(config.joint_names)
    urdf = config.resolved_urdf
    if urdf.startswith("sata:"):
        return list(robot_names(urdf.removeprefix("sata:")).joints)
    raise ValueError(f"joint_names is empty: list the order of observation.state for {urdf}")


def make_kinematics(config: SataConfig) -> SensorKinematics:
    """SensorKinematics of the configured tactile sensors, each anchored to its own hand's base link."""
    links = list(config.tactile_features.values())
    joints = default_joint_names(config)
    state_dim = config.robot_state_feature.shape[0]
    if state_dim != len(joints):
        raise ValueError(
            f"observation.state has width {state_dim}, but the joint order has {len(joints)} joints: {joints}"
        )
    bases = []
    for link in links:
        side = next((p for p in ("left_", "right_") if link.startswith(p)), "")
        bases.append(side + config.hand_base_link if side else config.hand_base_link)
    return SensorKinematics.from_urdf(resolve_urdf(config.resolved_urdf), joints, bases, links)


# --------------------------------------------------------------------------------------------------
# Backbones and execution


@functools.cache
def cpu_has_native_bf16() -> bool:
    """Whether this CPU computes bfloat16 natively (avx512_bf16 or AMX tiles) and oneDNN can use it."""
    try:
        native = torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()
        return bool(native and torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def use_cpu_bf16(config: SataConfig, device: torch.device, training: bool) -> bool:
    """``config.cpu_dtype`` resolved for a forward pass on ``device``: bf16 autocast only on the CPU. "auto"
    means bf16 for training a ResNet camera backbone on a CPU with native bf16, float32 otherwise;
    "bfloat16_training" bf16 for training any model on such a CPU (see the config field for the measurements
    behind both). Inference is float32 under both."""
    if device.type != "cpu" or config.cpu_dtype == "float32":
        return False
    if config.cpu_dtype == "bfloat16":
        return True
    if config.cpu_dtype == "bfloat16_training":
        return training and cpu_has_native_bf16()
    return training and config.backbone.startswith("resnet") and cpu_has_native_bf16()


def on_cpu(config: SataConfig) -> bool:
    """Whether the policy runs on the CPU (``config.device`` unset or "cpu")."""
    return config.device is None or str(config.device).startswith("cpu")


def use_channels_last(config: SataConfig) -> bool:
    """``config.channels_last`` resolved (None: on for a ResNet camera backbone trained in bf16 on this CPU)."""
    if config.channels_last is not None:
        return config.channels_last
    native = config.cpu_dtype in ("auto", "bfloat16_training") and cpu_has_native_bf16()
    bf16 = config.cpu_dtype == "bfloat16" or native
    return on_cpu(config) and bf16 and config.backbone.startswith("resnet")


def make_backbone(name: str, in_channels: int, cnn_width: int, pretrained: str | None) -> tuple[nn.Module, int]:
    """A CNN returning a feature map, and its channel count. 'cnn' is three stride-2 3x3 convolutions
    (spatial size / 8); 'resnet18' / 'resnet34' are torchvision's up to layer4 (spatial size / 32)."""
    if name == "cnn":
        w = cnn_width
        net = nn.Sequential(
            nn.Conv2d(in_channels, w // 2, 3, stride=2, padding=1), nn.GroupNorm(4, w // 2), nn.ReLU(),
            nn.Conv2d(w // 2, w, 3, stride=2, padding=1), nn.GroupNorm(4, w), nn.ReLU(),
            nn.Conv2d(w, w, 3, stride=2, padding=1), nn.GroupNorm(4, w), nn.ReLU(),
        )  # fmt: skip
        return net, w
    norm = FrozenBatchNorm2d if pretrained else nn.BatchNorm2d
    resnet = getattr(torchvision.models, name)(weights=pretrained, norm_layer=norm)
    if in_channels != 3:
        resnet.conv1 = nn.Conv2d(in_channels, 64, kernel_size=7, stride=2, padding=3, bias=False)
    return IntermediateLayerGetter(resnet, return_layers={"layer4": "feature_map"}), resnet.fc.in_features


def _features(backbone: nn.Module, x: Tensor) -> Tensor:
    out = backbone(x)
    return out["feature_map"] if isinstance(out, dict) else out


# --------------------------------------------------------------------------------------------------
# Tactile tokens


class TactileTokenizer(nn.Module):
    """Tactile images (B, S, C, H, W) and their poses (B, S, P) -> tokens (B, S, D).

    shared backbone -> feature map -> [FiLM by, or concatenation with, the pose encoding] -> average pool ->
    linear to the model width. The per-sensor identity embedding is added by the caller (as a positional
    embedding of the encoder)."""

    channels_last = False  # set by SataModel (use_channels_last)

    def __init__(self, config: SataConfig, in_channels: int):
        super().__init__()
        self.config = config
        self.backbone, channels = make_backbone(
            config.tactile_backbone, in_channels, config.cnn_width, config.pretrained_backbone_weights
        )
        self.pose_encoder = None
        if config.pose_usage == "token":
            bands = config.fourier_bands if config.pose_encoding == "fourier" else 0
            self.pose_encoder = FourierPoseEncoding(bands, config.fourier_length_scale_m, config.pose_rotation)
            if config.fusion == "film":
                self.film = FiLM(channels, self.pose_encoder.out_dim, config.film_hidden_dim)
            else:  # concatenation + a linear (1x1 conv) map back to the channel count
                self.concat_proj = nn.Conv2d(channels + self.pose_encoder.out_dim, channels, kernel_size=1)
        self.proj = nn.Linear(channels, config.dim_model)

    def forward(self, images: Tensor, poses: Tensor | None) -> Tensor:
        B, S = images.shape[:2]
        images = images.flatten(0, 1)  # (B*S, C, H, W)
        if self.channels_last:
            images = images.contiguous(memory_format=torch.channels_last)
        x = _features(self.backbone, images)  # (B*S, C', h, w)
        if self.pose_encoder is not None:
            cond = self.pose_encoder(poses.flatten(0, 1))  # (B*S, E)
            if self.config.fusion == "film":
                x = self.film(x, cond)
            else:
                cond_map = cond[:, :, None, None].expand(-1, -1, *x.shape[-2:])  # (B*S, E, h, w)
                x = self.concat_proj(torch.cat([x, cond_map], dim=1))  # (B*S, C', h, w)
        x = x.mean(dim=(-2, -1))  # (B*S, C')
        return self.proj(x).view(B, S, -1)  # (B, S, D)


# --------------------------------------------------------------------------------------------------
# The model


class SataModel(nn.Module):
    """Plain torch: ``forward(batch) -> (actions (B, chunk, A), (mu, log_var) or (None, None))``.

    batch: ``observation.state`` (B, J) raw joint positions, every camera key (B, 3, H, W) and tactile key
    (B, C, H, W) as normalised images, and in training ``action`` (B, chunk, A)."""

    def __init__(self, config: SataConfig, state_mean: Tensor | None = None, state_std: Tensor | None = None):
        super().__init__()
        self.config = config
        D = config.dim_model
        J = config.robot_state_feature.shape[0]
        A = config.action_feature.shape[0]
        self.camera_keys = config.camera_features
        self.tactile_keys = list(config.tactile_features)
        S = len(self.tactile_keys)
        # State statistics of the dataset (saved with the weights); the pipeline leaves the state raw for FK.
        self.register_buffer("state_mean", torch.zeros(J) if state_mean is None else state_mean.float().clone())
        self.register_buffer("state_std", torch.ones(J) if state_std is None else state_std.float().clone())
        if config.action_residual:
            if A != J:
                raise ValueError(f"action_residual needs actions in the state's joint order; action width {A}, "
                                 f"state width {J} (it is on by default at the cpu size: pass "
                                 f"--policy.action_residual=false)")  # fmt: skip
            # The action normalisation (the pipeline's, std floored: processor_sata.floor_std), so that the state
            # can be put in the action's normalised units; and which joints move in the demonstrations.
            self.register_buffer("action_mean", torch.zeros(A))
            self.register_buffer("action_std", torch.ones(A))
            self.register_buffer("residual_mask", torch.zeros(A))
            # The offsets' own statistics per chunk step and joint (m, rad), estimated from the first
            # ``residual_stats_batches`` training batches (``update_residual_stats``) and saved with the weights:
            # the network predicts offsets in these units, so its precision scales with how far a joint moves
            # within a chunk, not with the whole workspace (about 10-30x finer on card_slide's arm).
            C = config.chunk_size
            self.register_buffer("residual_mean", torch.zeros(C, A))
            self.register_buffer("residual_std", torch.ones(C, A))
            self.register_buffer("residual_sums", torch.zeros(3, C, A, dtype=torch.float64))  # count, sum, sum sq
            self.register_buffer("residual_batches", torch.zeros((), dtype=torch.long))

        self.kinematics = make_kinematics(config) if config.pose_usage != "none" else None
        pose_dim = pose_feature_dim(config.pose_rotation)

        # cVAE encoder over [CLS, state, action chunk] (training only; z = 0 at inference).
        if config.use_vae:
            self.vae_encoder = ACTEncoder(config, is_vae_encoder=True)
            self.vae_encoder_cls_embed = nn.Embedding(1, D)
            self.vae_encoder_state_proj = nn.Linear(J, D)
            self.vae_encoder_action_proj = nn.Linear(A, D)
            self.vae_encoder_latent_proj = nn.Linear(D, 2 * config.latent_dim)
            self.register_buffer(
                "vae_encoder_pos_enc", create_sinusoidal_pos_embedding(2 + config.chunk_size, D).unsqueeze(0)
            )  # (1, 2 + chunk, D)

        # Cameras: a shared backbone; feature-map pixels become tokens with 2D sine positions + a camera embedding.
        if self.camera_keys:
            channels = {config.input_features[k].shape[0] for k in self.camera_keys}
            if len(channels) != 1:
                raise ValueError(f"cameras must share a channel count; got {sorted(channels)}")
            self.backbone, cam_channels = make_backbone(
                config.backbone, channels.pop(), config.cnn_width, config.pretrained_backbone_weights
            )
            if not config.camera_keypoints:
                self.camera_proj = nn.Conv2d(cam_channels, D, kernel_size=1)
            else:
                K = config.camera_keypoints
                self.keypoint_attn = nn.Conv2d(cam_channels, K, kernel_size=1)  # K attention logits per cell
                self.keypoint_proj = nn.Linear(2 + cam_channels, D)  # [x, y, attended features] -> D
                self.keypoint_embed = nn.Embedding(K, D)
            if not config.camera_keypoints:  # the grid's 2D sine positions (keypoints carry their own (x, y))
                self.camera_pos_2d = ACTSinusoidalPositionEmbedding2d(D // 2)
                self._sine_pos_cache: dict[tuple, Tensor] = {}  # (h, w, device) -> (1, D, h, w); not saved
            self.camera_embed = nn.Embedding(len(self.camera_keys), D)

        # Tactile: one token per sensor, always present, with a learned identity embedding per sensor.
        if self.tactile_keys:
            shapes = {tuple(config.input_features[k].shape) for k in self.tactile_keys}
            if len(shapes) != 1:
                raise ValueError(f"tactile images share one backbone and must have one shape; got {sorted(shapes)}")
            self.tactile = TactileTokenizer(config, in_channels=shapes.pop()[0])
            self.sensor_embed = nn.Embedding(S, D)
        if config.pose_usage == "state":  # Tactile-Global: the raw poses of all sensors join the state token
            self.global_pose_encoder = FourierPoseEncoding(0, config.fourier_length_scale_m, config.pose_rotation)
        state_in = J + (S * pose_dim if config.pose_usage == "state" else 0)
        self.state_proj = nn.Linear(state_in, D)
        self.latent_proj = nn.Linear(config.latent_dim, D)
        self.use_env_state = bool(config.use_environment_state)
        if self.use_env_state:  # rung 0: the privileged state as one more token
            dims = config.environment_state_dims or list(range(config.env_state_feature.shape[0]))
            self.register_buffer("env_state_dims", torch.tensor(dims, dtype=torch.long), persistent=False)
            self.env_state_proj = nn.Linear(len(dims), D)
        self.state_estimate = config.state_estimate_dims is not None
        if self.state_estimate:  # the same token, from an estimate of those entries read from the cameras
            dims = list(config.state_estimate_dims)
            self.register_buffer("state_estimate_dims", torch.tensor(dims, dtype=torch.long), persistent=False)
            self.env_state_proj = nn.Linear(len(dims), D)
        # latent, state[, environment state or its estimate]
        self.token_pos_1d = nn.Embedding(3 if self.use_env_state or self.state_estimate else 2, D)
        self.state_estimate_pred: Tensor | None = None  # (B, len(dims)) normalised, set by each forward
        self.aux_state_pred: Tensor | None = None  # (B, len(aux dims)), set by each training forward
        if config.aux_state_weight:  # training only: the privileged state predicted from the encoder's output
            dims = config.aux_state_dims or list(range(config.env_state_feature.shape[0]))
            self.register_buffer("aux_state_dims", torch.tensor(dims, dtype=torch.long), persistent=False)
            self.aux_state_head = nn.Sequential(nn.Linear(D, D), nn.ReLU(), nn.Linear(D, len(dims)))

        self.channels_last = use_channels_last(config)
        if self.channels_last:  # the convolutions' weights in oneDNN's preferred layout (values unchanged)
            for name in ("backbone", "tactile"):
                if hasattr(self, name):
                    getattr(self, name).to(memory_format=torch.channels_last)
            if hasattr(self, "tactile"):
                self.tactile.channels_last = True

        if self.state_estimate:
            inputs = list(config.state_estimate_inputs)
            width = 0
            if "cameras" in inputs:  # each camera's flattened feature map
                width += sum(math.prod(f.shape[1:]) for f in self._feature_shapes_probe(config))
            width += J if "state" in inputs else 0  # the normalised joint positions
            width += S * D if "tactile" in inputs else 0  # the S tactile tokens, flattened
            self.state_estimate_head = nn.Sequential(nn.Linear(width, 256), nn.ReLU(),
                                                     nn.Linear(256, len(config.state_estimate_dims)))  # fmt: skip

        self.encoder = ACTEncoder(config)
        self.decoder = ACTDecoder(config)
        self.decoder_pos_embed = nn.Embedding(config.chunk_size, D)
        self.action_head = nn.Linear(D, A)
        for p in chain(self.encoder.parameters(), self.decoder.parameters()):
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)
        if config.cpu_fast_dropout:  # the ACT layers' dropout with cheaper masks on a CPU (sata.nn.fast_dropout)
            use_fast_dropout(self)

    # ----------------------------------------------------------------------------------------------
    def sensor_poses(self, state: Tensor) -> Tensor:
        """(B, J) raw joint positions -> (B, S, P) pose features in the configured anchor frame."""
        poses = self.kinematics(state)
        T = poses.T_base_sensor if self.config.anchor_frame == "hand" else poses.T_world_sensor  # (B, S, 4, 4)
        return pose_features(T, self.config.pose_rotation).to(state.dtype)  # (B, S, P)

    def tactile_tokens(self, batch: dict[str, Tensor]) -> tuple[Tensor, Tensor | None]:
        """(B, S, D) tokens and the (B, S, P) poses they were anchored with (None without poses)."""
        images = torch.stack([batch[k] for k in self.tactile_keys], dim=1)  # (B, S, C, H, W)
        poses = self.sensor_poses(batch[OBS_STATE]) if self.kinematics is not None else None
        return self.tactile(images, poses if self.config.pose_usage == "token" else None), poses

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, tuple[Tensor, Tensor] | tuple[None, None]]:
        state = batch[OBS_STATE]
        if not use_cpu_bf16(self.config, state.device, self.training):
            return self._forward(batch)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            actions, (mu, log_var) = self._forward(batch)
        if mu is not None:
            mu, log_var = mu.float(), log_var.float()
        return actions.float(), (mu, log_var)

    def _vae_cls(self, x: Tensor, pos: Tensor, key_padding: Tensor | None) -> Tensor:
        """The cVAE encoder's output at its CLS token, (B, D), from its input (2 + chunk, B, D): LeRobot's
        ``ACTEncoder`` with the last layer evaluated for the CLS query only (the other tokens' outputs of that
        layer are never read), the same computation as ``self.vae_encoder(x, pos, key_padding)[0]`` (a test
        compares them) at about two thirds of its cost."""
        layers = self.vae_encoder.layers
        for layer in layers[:-1]:
            x = layer(x, pos_embed=pos, key_padding_mask=key_padding)  # (2 + chunk, B, D)
        last = layers[-1]  # ACTEncoderLayer.forward, restricted to the query at position 0
        skip = x[:1]  # (1, B, D)
        if last.pre_norm:
            x = last.norm1(x)
        keys = x + pos  # (2 + chunk, B, D)
        y = last.self_attn(keys[:1], keys, value=x, key_padding_mask=key_padding)[0]  # (1, B, D)
        y = skip + last.dropout1(y)
        if last.pre_norm:
            skip = y
            y = last.norm2(y)
        else:
            y = last.norm1(y)
            skip = y
        y = last.linear2(last.dropout(last.activation(last.linear1(y))))
        y = skip + last.dropout2(y)
        if not last.pre_norm:
            y = last.norm2(y)
        return self.vae_encoder.norm(y)[0]  # (B, D)

    @torch.no_grad()
    def _feature_shapes_probe(self, config) -> list[Tensor]:
        """Each camera's features of a blank image of its input shape (batch 1), computed once at construction
        for their sizes; the backbone in eval mode, so that no normalisation statistics move."""
        was = self.training
        self.eval()
        blank = {k: torch.zeros(1, *config.input_features[k].shape) for k in self.camera_keys}  # (1, C, H, W) each
        feats = self._all_camera_features(blank)
        self.train(was)
        return [f.transpose(0, 1) if config.camera_keypoints else f for f in feats]  # (1, ...) each

    def _all_camera_features(self, batch: dict[str, Tensor]) -> list[Tensor]:
        """Each camera's features (``_camera_features`` or ``_camera_keypoints``), in ``camera_keys`` order. Cameras
        of one image size go through the shared backbone as one batch (C, B, ...) -> (C*B, ...): fewer, larger
        operations, and the same values, since every layer works per image (GroupNorm included)."""
        encode = self._camera_keypoints if self.config.camera_keypoints else self._camera_features
        images = [batch[k] for k in self.camera_keys]
        if len(images) < 2 or len({tuple(x.shape) for x in images}) != 1:
            return [encode(x) for x in images]
        out = encode(torch.cat(images, dim=0))  # (C*B, D, h, w), or (K, C*B, D) for keypoints
        return list(out.chunk(len(images), dim=1 if self.config.camera_keypoints else 0))

    def _camera_features(self, image: Tensor) -> Tensor:
        """(B, 3, H, W) -> (B, D, h, w): backbone, optional average pooling to camera_pool x camera_pool, 1x1
        projection (pooling first: the projection is linear, so the order does not change the result)."""
        if self.channels_last:
            image = image.contiguous(memory_format=torch.channels_last)
        fmap = _features(self.backbone, image)  # (B, C', h, w)
        pool = self.config.camera_pool
        if pool and (fmap.shape[-2] > pool or fmap.shape[-1] > pool):
            fmap = F.adaptive_avg_pool2d(fmap, pool)
        return self.camera_proj(fmap).contiguous()  # (B, D, h', w')

    def _camera_keypoints(self, image: Tensor) -> Tensor:
        """(B, 3, H, W) -> (K, B, D) spatial-softmax keypoint tokens (``config.camera_keypoints``)."""
        if self.channels_last:
            image = image.contiguous(memory_format=torch.channels_last)
        fmap = _features(self.backbone, image).float()  # (B, C', h, w)
        h, w = fmap.shape[-2:]
        attn = self.keypoint_attn(fmap).flatten(2).softmax(-1)  # (B, K, h*w)
        ys = torch.linspace(-1, 1, h, device=fmap.device)
        xs = torch.linspace(-1, 1, w, device=fmap.device)
        grid = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), dim=-1).reshape(h * w, 2)  # (h*w, 2) x, y
        xy = attn @ grid  # (B, K, 2)
        feats = attn @ fmap.flatten(2).transpose(1, 2)  # (B, K, C')
        tokens = self.keypoint_proj(torch.cat([xy, feats], dim=-1))  # (B, K, D)
        return tokens.transpose(0, 1)  # (K, B, D)

    def _camera_sine_pos(self, fmap: Tensor) -> Tensor:
        """ACT's 2D sine position embedding (1, D, h, w) of a feature map's grid. It depends only on (h, w), so
        it is computed once per grid size and device (the same float32 values as calling it every time)."""
        key = (fmap.shape[-2], fmap.shape[-1], fmap.device)
        pos = self._sine_pos_cache.get(key)
        if pos is None:
            with torch.no_grad():
                pos = self.camera_pos_2d(fmap[:1].detach())
            self._sine_pos_cache[key] = pos
        return pos

    def _forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, tuple[Tensor, Tensor] | tuple[None, None]]:
        cfg = self.config
        state = batch[OBS_STATE]  # (B, J) raw
        B = state.shape[0]
        state_n = (state - self.state_mean) / self.state_std.clamp_min(cfg.normalization_std_floor)  # (B, J)

        if cfg.use_vae and self.training and ACTION in batch:
            cls = self.vae_encoder_cls_embed.weight.expand(B, 1, -1)  # (B, 1, D)
            vae_in = torch.cat(
                [cls, self.vae_encoder_state_proj(state_n).unsqueeze(1), self.vae_encoder_action_proj(batch[ACTION])],
                dim=1,
            )  # (B, 2 + chunk, D)
            key_padding = None  # padded actions past an episode's end are masked out of the cVAE encoder
            if "action_is_pad" in batch:
                not_pad = torch.zeros(B, 2, dtype=torch.bool, device=state.device)  # CLS and state
                key_padding = torch.cat([not_pad, batch["action_is_pad"]], dim=1)  # (B, 2 + chunk)
            out = self._vae_cls(
                vae_in.permute(1, 0, 2), self.vae_encoder_pos_enc.permute(1, 0, 2), key_padding
            )  # (B, D): the CLS token
            latent_params = self.vae_encoder_latent_proj(out)  # (B, 2L)
            mu, log_var = latent_params.chunk(2, dim=-1)  # (B, L) each
            z = mu + log_var.mul(0.5).exp() * torch.randn_like(mu)
        else:
            mu = log_var = None
            z = torch.zeros(B, cfg.latent_dim, dtype=state.dtype, device=state.device)

        tokens, pos = [], []  # each (L_i, B, D) and (L_i, 1 or B, D)
        tactile, poses = self.tactile_tokens(batch) if self.tactile_keys else (None, None)
        state_in = state_n
        if cfg.pose_usage == "state":
            state_in = torch.cat([state_n, self.global_pose_encoder(poses).flatten(1)], dim=-1)  # (B, J + S*P)
        tokens += [self.latent_proj(z).unsqueeze(0), self.state_proj(state_in).unsqueeze(0)]  # (1, B, D) each
        camera_feats = self._all_camera_features(batch)  # each (B, D, h, w), or (K, B, D) keypoints
        if self.use_env_state:
            env_state = batch[OBS_ENV_STATE].index_select(-1, self.env_state_dims)  # (B, len(dims)), normalised
            tokens.append(self.env_state_proj(env_state).unsqueeze(0))  # (1, B, D)
        elif self.state_estimate:
            flat = []  # each (B, n_i)
            if "cameras" in cfg.state_estimate_inputs:
                flat += [f.transpose(0, 1).flatten(1) if cfg.camera_keypoints else f.flatten(1) for f in camera_feats]
            if "state" in cfg.state_estimate_inputs:
                flat.append(state_n)  # (B, J)
            if "tactile" in cfg.state_estimate_inputs:
                flat.append(tactile.flatten(1))  # (B, S, D) -> (B, S*D)
            estimate = self.state_estimate_head(torch.cat(flat, dim=1))  # (B, len(dims)), normalised units
            self.state_estimate_pred = estimate.float()
            tokens.append(self.env_state_proj(estimate).unsqueeze(0))  # (1, B, D)
        pos += [self.token_pos_1d.weight[:, None][i : i + 1] for i in range(len(tokens))]  # (1, 1, D) each
        for i, fmap in enumerate(camera_feats):  # (B, D, h, w), or (K, B, D) keypoints
            if cfg.camera_keypoints:
                tokens.append(fmap)  # (K, B, D)
                pos.append((self.keypoint_embed.weight + self.camera_embed.weight[i])[:, None])  # (K, 1, D)
                continue
            cam_pos = self._camera_sine_pos(fmap) + self.camera_embed.weight[i][None, :, None, None]  # (1, D, h, w)
            tokens.append(fmap.flatten(2).permute(2, 0, 1))  # (h*w, B, D)
            pos.append(cam_pos.flatten(2).permute(2, 0, 1))  # (h*w, 1, D)
        if tactile is not None:
            tokens.append(tactile.permute(1, 0, 2))  # (S, B, D)
            pos.append(self.sensor_embed.weight[:, None])  # (S, 1, D)
        x = torch.cat(tokens, dim=0)  # (L, B, D)
        pos_embed = torch.cat(pos, dim=0)  # (L, 1, D)

        memory = self.encoder(x, pos_embed=pos_embed)  # (L, B, D)
        self.aux_state_pred = None
        if cfg.aux_state_weight and self.training:
            self.aux_state_pred = self.aux_state_head(memory.mean(dim=0)).float()  # (B, len(aux dims))
        queries = torch.zeros(cfg.chunk_size, B, cfg.dim_model, dtype=x.dtype, device=x.device)
        out = self.decoder(
            queries, memory, encoder_pos_embed=pos_embed, decoder_pos_embed=self.decoder_pos_embed.weight.unsqueeze(1)
        )  # (chunk, B, D)
        actions = self.action_head(out.transpose(0, 1))  # (B, chunk, A)
        if cfg.action_residual:  # the chunk as an offset from the current joint state, in the offsets' units
            offset = actions.float() * self.residual_std + self.residual_mean  # (B, chunk, A) m, rad
            absolute_n = (state[:, None, :] + offset - self.action_mean) / self.action_std  # (B, chunk, A)
            actions = torch.where(self.residual_mask.bool(), absolute_n, actions.float())  # normalised absolute
        return actions, (mu, log_var)

    def residual_loss_scale(self) -> Tensor:
        """(chunk, A): the factor that turns an error in normalised absolute action units into one in the
        offsets' normalised units (action_std / residual_std on the offset joints, 1 elsewhere)."""
        scale = self.action_std / self.residual_std  # (chunk, A)
        return torch.where(self.residual_mask.bool(), scale, torch.ones_like(scale))

    @torch.no_grad()
    def update_residual_stats(self, batch: dict[str, Tensor]) -> None:
        """Accumulates the offsets (target - current joint state, per chunk step) of one training batch into
        the running mean and std, during the first ``config.residual_stats_batches`` batches."""
        if int(self.residual_batches) >= self.config.residual_stats_batches:
            return
        actions = batch[ACTION].float() * self.action_std + self.action_mean  # (B, chunk, A) m, rad
        offset = (actions - batch[OBS_STATE][:, None, :].float()).double()  # (B, chunk, A)
        valid = torch.ones_like(offset[..., :1])
        if "action_is_pad" in batch:
            valid = (~batch["action_is_pad"]).unsqueeze(-1).double()  # (B, chunk, 1)
        self.residual_sums[0] += valid.sum(0).expand_as(self.residual_sums[0])
        self.residual_sums[1] += (offset * valid).sum(0)
        self.residual_sums[2] += (offset.square() * valid).sum(0)
        n = self.residual_sums[0].clamp_min(1)
        mean = self.residual_sums[1] / n
        var = (self.residual_sums[2] / n - mean.square()).clamp_min(0)
        self.residual_mean.copy_(mean.float())
        self.residual_std.copy_(var.sqrt().float().clamp_min(self.config.normalization_std_floor))
        self.residual_batches += 1


# --------------------------------------------------------------------------------------------------
# Augmentation


def random_shift(images: Tensor, pad: int, generator: torch.Generator | None = None) -> Tensor:
    """DrQ's random shift: (B, C, H, W) replicate-padded by ``pad`` pixels, then cropped back to (H, W) at a
    random integer offset in [0, 2 pad] per sample (so each image moves by up to ``pad`` pixels)."""
    if pad == 0:
        return images
    B, _, H, W = images.shape
    padded = F.pad(images, (pad, pad, pad, pad), mode="replicate")  # (B, C, H + 2p, W + 2p)
    dy = torch.randint(0, 2 * pad + 1, (B,), generator=generator, device=images.device)
    dx = torch.randint(0, 2 * pad + 1, (B,), generator=generator, device=images.device)
    # Every (H, W) window of the padded image as a view, then one gather of the chosen window per sample (the
    # same values as indexing rows and columns per pixel, in one copy of B*C*H*W elements).
    windows = padded.unfold(2, H, 1).unfold(3, W, 1)  # (B, C, 2p + 1, 2p + 1, H, W), a view
    return windows[torch.arange(B, device=images.device), :, dy, dx]  # (B, C, H, W)


# --------------------------------------------------------------------------------------------------
# The LeRobot policy


class SataPolicy(PreTrainedPolicy):
    """LeRobot policy around ``SataModel``: ``forward(batch) -> (loss, info)``, ``select_action`` with an action
    queue (or temporal ensembling), ``predict_action_chunk``. Never mutates its input batch."""

    config_class = SataConfig
    name = "sata"

    def __init__(self, config: SataConfig, dataset_stats: dict | None = None, **kwargs):
        super().__init__(config)
        config.validate_features()
        self.config = config
        if config.cpu_malloc_tuning and on_cpu(config):
            tune_glibc_malloc()  # process-wide, once: the allocator reuses a step's large blocks (sata.utils.malloc)
        mean = std = None
        if dataset_stats and OBS_STATE in dataset_stats:
            mean = torch.as_tensor(dataset_stats[OBS_STATE]["mean"], dtype=torch.float32)
            std = torch.as_tensor(dataset_stats[OBS_STATE]["std"], dtype=torch.float32)
        self.model = SataModel(config, mean, std)
        if config.action_residual and dataset_stats and ACTION in dataset_stats:
            from sata.policies.sata.processor_sata import floor_std

            floored = floor_std({ACTION: dataset_stats[ACTION]}, config.normalization_std_floor)[ACTION]
            raw_std = torch.as_tensor(dataset_stats[ACTION]["std"], dtype=torch.float32)
            self.model.action_mean.copy_(torch.as_tensor(floored["mean"], dtype=torch.float32))
            self.model.action_std.copy_(torch.as_tensor(floored["std"], dtype=torch.float32))
            # Joints that move (std above 10x the floor) are predicted as offsets from their current value; a
            # joint held at a constant target keeps the absolute prediction (its offset would be its deflection
            # divided by a floored std: a large number to cancel).
            self.model.residual_mask.copy_((raw_std > 10 * config.normalization_std_floor).float())
        # Exponential moving average of the weights (diffusion_policy's EMA), off unless config.ema_decay > 0:
        # ``update()`` (lerobot-train calls it after every optimizer step) moves it towards the trained weights,
        # inference runs it, and it is saved with them (``model_ema.*``, ``ema_updates``), so a checkpoint is
        # evaluated with its averaged weights and a resumed run continues the average.
        self.model_ema: SataModel | None = None
        if config.ema_decay > 0:
            # The config and the kinematics are shared (memo), not copied: only tensors are averaged.
            self.model_ema = copy.deepcopy(self.model, memo={id(config): config, id(self.model.kinematics):
                                                             self.model.kinematics}).requires_grad_(False)  # fmt: skip
            self.register_buffer("ema_updates", torch.zeros((), dtype=torch.long))
        if config.temporal_ensemble_coeff is not None:
            self.temporal_ensembler = ACTTemporalEnsembler(config.temporal_ensemble_coeff, config.chunk_size)
        self.reset()

    def get_optim_params(self):
        return self.model.parameters()  # not model_ema's

    def ema_decay_now(self) -> float:
        """The decay of the next update: ``min(ema_decay, (1 + n) / (10 + n))`` after n updates (the warm-up of
        TensorFlow's ExponentialMovingAverage), so the first averages are not dominated by the random init."""
        n = int(self.ema_updates)
        return min(self.config.ema_decay, (1 + n) / (10 + n))

    @torch.no_grad()
    def update(self) -> None:
        """After an optimizer step (lerobot-train calls ``policy.update()`` when a policy has one): the EMA moves
        towards the weights, ``ema = decay * ema + (1 - decay) * weights``; buffers (statistics) are copied."""
        if self.model_ema is None:
            return
        decay = self.ema_decay_now()
        ema, now = list(self.model_ema.parameters()), [p.detach() for p in self.model.parameters()]
        torch._foreach_lerp_(ema, now, 1.0 - decay)  # ema += (1 - decay) * (now - ema)
        for e, b in zip(self.model_ema.buffers(), self.model.buffers(), strict=True):
            e.copy_(b)
        self.ema_updates += 1

    @property
    def inference_model(self) -> SataModel:
        """The weights inference runs: the EMA where training kept one, else the trained weights."""
        return self.model if self.model_ema is None else self.model_ema

    def reset(self) -> None:
        if self.config.temporal_ensemble_coeff is not None:
            self.temporal_ensembler.reset()
        else:
            self._action_queue = deque(maxlen=self.config.n_action_steps)

    def _check(self, batch: dict[str, Tensor], training: bool) -> None:
        required = [OBS_STATE, *self.model.camera_keys, *self.model.tactile_keys]
        reads_env = self.model.use_env_state or (
            training and (bool(self.config.aux_state_weight) or self.model.state_estimate)
        )
        required += ([OBS_ENV_STATE] if reads_env else []) + ([ACTION] if training else [])
        missing = [k for k in required if k not in batch]
        if missing:
            raise KeyError(f"batch lacks {missing}; it has: {sorted(batch)}")
        for key in required:
            value = batch[key]
            if not torch.is_tensor(value):  # NumPy arrays, lists: what LeRobot's preprocessor turns into tensors
                raise TypeError(f"{key!r} is a {type(value).__name__}; expected a torch.Tensor (batch first), as "
                                "the checkpoint's policy_preprocessor makes it")  # fmt: skip
            # Fast path: a finite sum means every element is finite (NaN and inf propagate); a sum that is not
            # finite is either a bad element or an overflow of large finite values, which the full check tells.
            if (
                torch.is_tensor(value) and value.is_floating_point() and not torch.isfinite(value.sum())
                and not torch.isfinite(value).all()
            ):  # fmt: skip
                raise ValueError(f"{key!r} contains NaN or infinite values")
        width = batch[OBS_STATE].shape[-1]
        if width != self.config.robot_state_feature.shape[0]:
            raise ValueError(
                f"observation.state has width {width}; expected {self.config.robot_state_feature.shape[0]}"
            )

    @torch.no_grad()
    def predict_action_chunk(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        self.eval()
        self._check(batch, training=False)
        return self.inference_model(batch)[0]  # (B, chunk, A)

    @torch.no_grad()
    def select_action(self, batch: dict[str, Tensor], **kwargs) -> Tensor:
        self.eval()
        if self.config.temporal_ensemble_coeff is not None:
            return self.temporal_ensembler.update(self.predict_action_chunk(batch))
        if len(self._action_queue) == 0:
            actions = self.predict_action_chunk(batch)[:, : self.config.n_action_steps]  # (B, n, A)
            self._action_queue.extend(actions.transpose(0, 1))  # n x (B, A)
        return self._action_queue.popleft()

    def forward(self, batch: dict[str, Tensor]) -> tuple[Tensor, dict]:
        self._check(batch, training=True)
        if self.training and self.config.camera_shift_px:  # a new dict: the caller's batch is not mutated
            batch = {
                **batch,
                **{k: random_shift(batch[k], self.config.camera_shift_px) for k in self.model.camera_keys},
            }
        if self.config.action_residual and self.training:
            self.model.update_residual_stats(batch)
        actions_hat, (mu, log_var) = self.model(batch)
        abs_err = F.l1_loss(batch[ACTION], actions_hat, reduction="none")  # (B, chunk, A)
        if self.config.action_residual:  # the loss in the offsets' units (else their precision is not learned)
            abs_err = abs_err * self.model.residual_loss_scale()  # (B, chunk, A)
        valid = (
            ~batch["action_is_pad"].unsqueeze(-1)
            if "action_is_pad" in batch
            else torch.ones_like(abs_err[..., :1], dtype=torch.bool)
        )
        l1 = (abs_err * valid).sum() / (valid.sum() * abs_err.shape[-1]).clamp_min(1)
        info = {"l1_loss": l1.item()}
        loss = l1
        if mu is not None:
            kld = (-0.5 * (1 + log_var - mu.pow(2) - log_var.exp())).sum(-1).mean()
            info["kld_loss"] = kld.item()
            loss = l1 + self.config.kl_weight * kld
        if self.model.state_estimate:  # the estimate read back as a token, learnt against the recorded state
            target = batch[OBS_ENV_STATE].index_select(-1, self.model.state_estimate_dims).float()  # (B, len(dims))
            est = F.l1_loss(self.model.state_estimate_pred, target)
            info["state_estimate_loss"] = est.item()
            loss = loss + self.config.state_estimate_weight * est
        if self.model.aux_state_pred is not None:  # the privileged state as a training signal (normalised units)
            target = batch[OBS_ENV_STATE].index_select(-1, self.model.aux_state_dims).float()  # (B, len(dims))
            aux = F.l1_loss(self.model.aux_state_pred, target)
            info["aux_state_loss"] = aux.item()
            loss = loss + self.config.aux_state_weight * aux
        return loss, info
