"""Configuration of the SaTA policy family: one model, every method of the paper a preset of it.

Paper: "Policy Architecture and Training", "Baseline Methods" and the ablation table. Registered with LeRobot
as ``--policy.type=sata``; ``--policy.method`` picks the method and ``--policy.size`` the size preset.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import torch
from lerobot.configs import NormalizationMode, PreTrainedConfig
from lerobot.configs.types import FeatureType
from lerobot.optim import AdamConfig
from lerobot.optim.optimizers import OptimizerConfig
from lerobot.optim.schedulers import LRSchedulerConfig
from torch.optim.lr_scheduler import LambdaLR


@OptimizerConfig.register_subclass("sata_adam")
@dataclass
class FusedAdamConfig(AdamConfig):
    """LeRobot's ``adam`` (same fields, same update rule) built with torch's fused kernel where the parameters'
    device has one (CPU and CUDA): one kernel for all parameters instead of a Python loop of about ten small
    operations per parameter tensor (135 tensors at the cpu size: 4.2 ms -> 1.0 ms a step on this machine). The
    result equals the loop's up to float rounding (tests/test_speed_options.py). ``fused=False``: the loop."""

    fused: bool | None = None  # None: fused where the device supports it

    def build(self, params) -> torch.optim.Optimizer:
        kwargs = asdict(self)
        kwargs.pop("grad_clip_norm")
        fused = kwargs.pop("fused")
        params = [dict(p, params=list(p["params"])) if isinstance(p, dict) else p for p in params]  # param groups
        tensors = [t for p in params for t in (p["params"] if isinstance(p, dict) else [p])]
        if fused is None:
            fused = bool(tensors) and all(t.device.type in ("cpu", "cuda") and t.is_floating_point() for t in tensors)
        return torch.optim.Adam(params, **kwargs, fused=fused)


@LRSchedulerConfig.register_subclass("sata_cosine")
@dataclass
class CosineToFinalSchedulerConfig(LRSchedulerConfig):
    """Linear warm-up over ``num_warmup_steps`` (at most a tenth of the run), then a half cosine from the
    optimizer's lr down to ``final_lr`` exactly at the run's last step (``lerobot-train --steps``), whatever that
    number is.

    LeRobot's ``cosine_decay_with_warmup`` needs its decay length in advance and rescales the warm-up when a run
    is shorter; this one always ends at the last step. Resuming a run with a larger ``--steps`` than it started
    with changes the schedule from that step on (the step count is all the schedule stores).
    """

    num_warmup_steps: int | None = 0
    peak_lr: float = 1e-4  # the optimizer's lr (set from SataConfig.optimizer_lr by the preset)
    final_lr: float = 1e-5

    def build(self, optimizer: torch.optim.Optimizer, num_training_steps: int) -> LambdaLR:
        # The warm-up takes at most a tenth of the run, so that a short run (the demo's 200 steps, a test's
        # few) still reaches the peak lr and decays from it.
        warmup = min(int(self.num_warmup_steps or 0), int(num_training_steps) // 10)
        total = max(int(num_training_steps), warmup + 1)
        floor = self.final_lr / self.peak_lr

        def factor(step: int) -> float:  # multiplies the optimizer's lr (= peak_lr)
            if step < warmup:
                return (step + 1) / (warmup + 1)
            progress = min(step - warmup, total - 1 - warmup) / max(total - 1 - warmup, 1)  # 0 .. 1
            return floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * progress))

        return LambdaLR(optimizer, factor, -1)


# method -> the fields it sets. Every method shares the transformer; only the input representation differs.
METHODS: dict[str, dict[str, object]] = {
    # Cameras and joint states only.
    "vision_only": {"tactile_mode": "none", "pose_usage": "none"},
    # One token per tactile sensor, no pose.
    "tactile_flat": {"tactile_mode": "tokens", "pose_usage": "none"},
    # Tactile tokens as in tactile_flat; all sensor poses appended to the state token.
    "tactile_global": {"tactile_mode": "tokens", "pose_usage": "state", "anchor_frame": "hand",
                       "pose_encoding": "raw"},
    # SaTA: each token's features modulated (FiLM) by the Fourier encoding of its pose in the hand frame.
    "sata": {"tactile_mode": "tokens", "pose_usage": "token", "anchor_frame": "hand", "pose_encoding": "fourier",
             "fusion": "film"},
    # Ablations of the paper's Table II.
    "sata_concat": {"tactile_mode": "tokens", "pose_usage": "token", "anchor_frame": "hand",
                    "pose_encoding": "fourier", "fusion": "concat"},
    "sata_raw_pose": {"tactile_mode": "tokens", "pose_usage": "token", "anchor_frame": "hand",
                      "pose_encoding": "raw", "fusion": "film"},
    "sata_world": {"tactile_mode": "tokens", "pose_usage": "token", "anchor_frame": "world",
                   "pose_encoding": "fourier", "fusion": "film"},
    # The learnability ladder's rung 0 (not a method of the paper): joint state plus the task's privileged
    # low-dimensional state (observation.environment_state: object poses, hidden task parameters), no images.
    # Its success rate is the ceiling of the pipeline (data, chunking, normalisation, inference) on a task.
    "privileged_state": {"tactile_mode": "none", "pose_usage": "none", "use_cameras": False,
                         "use_environment_state": True},
}  # fmt: skip

# size -> the fields it sets.
SIZES: dict[str, dict[str, object]] = {
    # The paper's scale (a GPU): ResNet18 for cameras and tactile images, ACT's original widths, chunks of 100.
    "paper": {"backbone": "resnet18", "tactile_backbone": "resnet18", "dim_model": 512, "n_heads": 8,
              "dim_feedforward": 3200, "n_encoder_layers": 4, "n_decoder_layers": 4, "n_vae_encoder_layers": 4,
              "chunk_size": 100, "n_action_steps": 100, "cnn_width": 64, "camera_pool": 0,
              "action_residual": False, "dropout": 0.1, "optimizer_lr": 1e-4, "lr_schedule": "constant",
              "lr_warmup_steps": 0},
    # Small enough to train on two CPU cores: a narrow CNN, a transformer of width 128 with 2 encoder and 2
    # decoder layers. The cpu recipe (docs/results.md, sessions 24-25): Adam at 1e-3, 500 steps of warm-up, a
    # cosine down to lr_final at the last step, no dropout, width 128 (rung 0 on the varied-posture usb_mate:
    # 1-4/40 at width 64 with the paper's constant 1e-4; 2-9/40 at width 64 with this optimizer; 11-15/40 at
    # width 128). Width 128 costs 2.3x a width-64 update on rung 0 and about 2x on the image methods.
    "cpu": {"backbone": "cnn", "tactile_backbone": "cnn", "dim_model": 128, "n_heads": 4, "dim_feedforward": 512,
            "n_encoder_layers": 2, "n_decoder_layers": 2, "n_vae_encoder_layers": 2, "chunk_size": 20,
            "n_action_steps": 10, "cnn_width": 32, "camera_pool": 4, "action_residual": True, "dropout": 0.0,
            "optimizer_lr": 1e-3, "lr_schedule": "cosine", "lr_warmup_steps": 500},
}  # fmt: skip

TACTILE_MODES = ("none", "tokens")
POSE_USAGES = ("none", "state", "token")
POSE_ENCODINGS = ("fourier", "raw")
FUSIONS = ("film", "concat")
ANCHOR_FRAMES = ("hand", "world")
BACKBONES = ("cnn", "resnet18", "resnet34")
STATE_ESTIMATE_INPUTS = ("cameras", "state", "tactile")  # what state_estimate_dims' MLP may read
CPU_DTYPES = ("float32", "bfloat16", "bfloat16_training", "auto")  # SataConfig.cpu_dtype


def choices() -> dict[str, tuple]:
    """The SataConfig fields that take one of a few names, with those names (``--policy.<field>``)."""
    return {"method": tuple(METHODS), "size": tuple(SIZES), "tactile_mode": TACTILE_MODES,
            "pose_usage": POSE_USAGES, "pose_encoding": POSE_ENCODINGS, "fusion": FUSIONS,
            "anchor_frame": ANCHOR_FRAMES, "backbone": BACKBONES, "tactile_backbone": BACKBONES,
            "pose_rotation": ("rotvec", "rot6d"), "cpu_dtype": CPU_DTYPES}  # fmt: skip


class SataConfigError(Exception):
    """A SataConfig field that is unknown or inconsistent; the message names the field and what was expected.

    Deliberately not a ValueError: draccus (the parser behind ``lerobot-train``) replaces a ValueError or TypeError
    raised while it builds a config with "Couldn't instantiate class SataConfig", which loses the message; any
    other exception's message reaches the user."""


def _choose(name: str, value: object, known: tuple) -> None:
    if value not in known:
        raise SataConfigError(f"unknown {name} {value!r}; known: {', '.join(map(str, known))}")


@PreTrainedConfig.register_subclass("sata")
@dataclass
class SataConfig(PreTrainedConfig):
    """ACT with spatially-anchored tactile tokens (and its baselines, as presets).

    Fields left as None are filled from ``method`` and ``size`` in ``__post_init__``; any field given
    explicitly wins over the preset. Inputs: ``observation.state`` (joint positions, rad/m, in ``joint_names``
    order), camera images ``observation.images.*`` and tactile images (image features whose key starts with
    ``tactile_key_prefix``, or those named in ``tactile_links``). Output: ``action``, target joint positions.
    """

    # ---- method and size presets
    method: str = "sata"  # one of METHODS
    size: str = "cpu"  # one of SIZES

    # ---- the hand (poses are computed inside the policy from observation.state)
    # A URDF path, or "sata:right" / "sata:left" / "sata:bimanual" for the packaged hand, or "sata:auto": the
    # packaged robot the inputs belong to ("sata:bimanual" when observation.state has its 56 joints or a tactile
    # image key names a "left_" / "right_" sensor, as usb_mate's do; "sata:right" otherwise).
    urdf: str = "sata:auto"
    # The order of observation.state; empty: the packaged hand's (sata.robot.ROBOT_JOINTS, prefixed if bimanual).
    joint_names: list[str] = field(default_factory=list)
    # The hand frame. On a bimanual robot, a sensor link "left_x" is anchored to "left_<hand_base_link>".
    hand_base_link: str = "palm"
    # Tactile image key -> URDF sensor link. Empty: every image key "<prefix><name>" maps to link "<name>_tactile".
    tactile_links: dict[str, str] = field(default_factory=dict)
    tactile_key_prefix: str = "observation.images.tactile_"
    # Camera tokens (None: from the method preset; True for every method of the paper).
    use_cameras: bool | None = None
    # A token of observation.environment_state (None: from the method preset; only the privileged rung 0 uses it).
    use_environment_state: bool | None = None
    # Which entries of observation.environment_state that token reads (None: all). A ladder diagnostic: which
    # part of the privileged state a policy needs (card_slide: 0-8 the deck's pose9, 9 the target fan angle,
    # 10 the card's fan angle, 11-38 the 28 joint velocities; docs/envs.md).
    environment_state_dims: list[int] | None = None
    # Training only: the weight of an auxiliary loss that predicts observation.environment_state (normalised, the
    # entries aux_state_dims, None: all) from the encoder's output, averaged over its tokens, with a small MLP:
    # the privileged state as a training signal, never as an input (the policy does not read it at inference,
    # so evaluation needs no privileged state). 0: off, LeRobot ACT's loss. Needs a dataset recorded with
    # `sata collect --privileged-state`.
    aux_state_weight: float = 0.0
    aux_state_dims: list[int] | None = None
    # The environment-state token of rung 0, estimated instead of read: entries state_estimate_dims (None: off)
    # of observation.environment_state are predicted from the cameras' features (an MLP on their flattened
    # maps, the perception probe's design, scripts/perception_probe.py) and the estimate, in normalised units,
    # is the token. Trained with an L1 loss against the recorded state (weight state_estimate_weight) plus the
    # action loss through the token; inference needs no privileged state. Not with use_environment_state.
    state_estimate_dims: list[int] | None = None
    state_estimate_weight: float = 1.0
    # What the estimate's MLP reads, any of: "cameras" (the cameras' flattened feature maps, the design above),
    # "state" (the normalised joint positions), "tactile" (the tactile tokens, flattened: touch and, with
    # anchoring, where it was felt). Added because the cameras alone confuse a card's angle with where the thumb
    # sits on it (docs/results.md session 14); measured in session 30, all three lifted card_slide's seed 0 to 85 %
    # (seed 1: 75 %) without a more accurate estimate, and blanking the pads changed nothing.
    state_estimate_inputs: list[str] = field(default_factory=lambda: ["cameras"])

    # ---- the representation (None: from the method preset)
    tactile_mode: str | None = None  # "none" | "tokens"
    pose_usage: str | None = None  # "none" | "state" (appended to the state token) | "token" (per tactile token)
    pose_encoding: str | None = None  # "fourier" | "raw" (the scaled pose, no bands)
    fusion: str | None = None  # "film" | "concat" (pose features concatenated to the tactile features)
    anchor_frame: str | None = None  # "hand" (T_base_sensor) | "world" (T_world_sensor)
    # Rotation representation of the pose: "rot6d" is continuous; "rotvec" is the paper's 3D rotation but sits on
    # its discontinuity for our fingertips (see docs/kinematics.md).
    pose_rotation: str = "rot6d"
    fourier_bands: int = 10
    fourier_length_scale_m: float = 0.1
    film_hidden_dim: int = 128

    # ---- architecture (None: from the size preset)
    backbone: str | None = None  # camera backbone: "cnn" | "resnet18" | "resnet34"
    tactile_backbone: str | None = None  # shared tactile backbone
    pretrained_backbone_weights: str | None = None  # torchvision weights name; None (cannot download here)
    cnn_width: int | None = None  # channels of the narrow CNN's last layer
    # Camera tokens: the backbone's feature map average-pooled to camera_pool x camera_pool (adaptive pooling;
    # camera_pool**2 tokens per camera) before the projection to the model width. 0: the map as it is (ACT's
    # one token per feature-map pixel; 8 x 8 = 64 tokens per 64 x 64 camera with the narrow CNN).
    camera_pool: int | None = None
    # Camera tokens: 0 -> the (pooled) feature-map grid above; K > 0 -> K spatial-softmax keypoints per camera
    # (robomimic's and diffusion_policy's image encoder): each of K learned 1x1 attention maps is softmaxed over
    # the feature map, and its token is the projection of the expected (x, y) in [-1, 1] and the attended
    # features, with a learned embedding per keypoint. Sub-cell positions instead of averages over 2x2 cells.
    camera_keypoints: int = 0
    dim_model: int | None = None
    n_heads: int | None = None
    dim_feedforward: int | None = None
    feedforward_activation: str = "relu"
    pre_norm: bool = False
    n_encoder_layers: int | None = None
    # Every decoder layer's output feeds the next (the original ACT used only the first layer's output: a known
    # indexing bug, which LeRobot reproduces with n_decoder_layers=1).
    n_decoder_layers: int | None = None
    use_vae: bool = True
    latent_dim: int = 32
    n_vae_encoder_layers: int | None = None
    # None: the size's (ACT's 0.1 at paper; 0 at cpu, where the width-128 rung-0 runs of session 24 trained
    # without it).
    dropout: float | None = None
    kl_weight: float = 10.0

    # ---- execution (speed only; none of these changes the parameters or what a checkpoint contains)
    # Compute dtype of the forward pass on the CPU. "bfloat16_training" (the default since session 36): bfloat16
    # autocast in training where the CPU computes bf16 natively (avx512_bf16 or AMX, see
    # modeling_sata.cpu_has_native_bf16), float32 elsewhere, and float32 inference (batch-1 inference in bf16 was
    # slower); the loss, the state normalisation and the outputs stay float32. On the AMD EPYC (avx512_bf16)
    # development machine a cpu-preset `sata` step took 434 against 808 ms in float32 (`sata bench train`), and
    # a bulb_install policy trained so installed 40 of 40 against float32's 36 of 40 (same seed; docs/benchmarks.md,
    # "Session 36"). "float32": never bf16. "bfloat16": autocast in training and inference. "auto" (the default
    # until session 36, kept so that its checkpoints resume as trained): bf16 training only for a ResNet camera
    # backbone, where an earlier machine (with AMX) measured the narrow CNN's step at 1.2x float32's time.
    # Ignored on other devices.
    cpu_dtype: str = "bfloat16_training"
    # Backbones (camera and tactile CNNs) in channels_last memory format, oneDNN's preferred layout on CPU (values
    # unchanged). None: on where the CPU trains a ResNet camera backbone in bf16 (cpu_dtype "auto" or "bfloat16" on
    # a CPU with native bf16), where it was faster (training and float32 inference); off elsewhere (the narrow
    # CNN in float32 got slower with it).
    channels_last: bool | None = None
    # Dropout of the transformer layers on the CPU with masks from 15-bit lanes of 64-bit random draws
    # (sata.nn.fast_dropout): the same drop probability up to 2**-15 (0.1 -> 0.100006) and the same expectation,
    # at about a third of torch's bernoulli_ cost; the attention weights are not averaged over heads in training
    # (ACT discards them). Masks are a different random sample than F.dropout's. False: torch's own layers.
    # Evaluation and other devices are unaffected.
    cpu_fast_dropout: bool = True
    # On a CPU, set glibc's malloc to reuse freed large blocks instead of unmapping them (process-wide, once, when
    # the policy is built; sata.utils.malloc): a step's 4 MiB activations otherwise page-fault afresh every step.
    # Values unchanged. The environment variable SATA_MALLOC_TUNING=0 also turns it off.
    cpu_malloc_tuning: bool = True

    # Training-time random shift of camera images (DrQ): replicate-pad by this many pixels, crop back at a random
    # offset per sample. Tactile images are never shifted (their pixels are sensor coordinates). None: 0 at both
    # sizes. The cpu size shifted by 4 until session 7: on card_slide's fixed head camera, where the finish is
    # about one pixel of the card's corner, the unshifted runs did better at equal steps in both pairs measured
    # (vision_only 25 % against 15 %, sata 10 % against 5 % at 3,000 steps; docs/results.md, sessions 5-6).
    camera_shift_px: int | None = None

    # Predict the action chunk as an offset from the current joint state (for the joints that move in the
    # demonstrations): actions = state + offset. The network predicts the offset normalised by the offsets'
    # own mean and std per chunk step and joint (estimated from the first training batches), and the L1 loss
    # is taken in those units. The targets of a position-controlled hand are the state plus a small lead, so
    # the network learns the small part at the precision of the small part: with absolute targets a 1 %
    # error of card_slide's workspace is 0.3-0.5 mm and 4 mrad per joint, several times the task's tolerance.
    # None: on at the cpu size (it is the cpu recipe: docs/results.md), off at paper (ACT's absolute targets).
    action_residual: bool | None = None
    # Training batches whose offsets set the offsets' normalisation (per chunk step and joint) under
    # action_residual; the statistics then freeze and are saved with the weights.
    residual_stats_batches: int = 20

    # ---- chunks and inference
    chunk_size: int | None = None
    n_action_steps: int | None = None
    temporal_ensemble_coeff: float | None = None  # None: off (LeRobot measured it hurting in simulation)

    # ---- normalisation: state stays raw in the pipeline (forward kinematics needs radians); the model
    # normalises its state token with the dataset's statistics, which it saves with its weights.
    normalization_mapping: dict[str, NormalizationMode] = field(
        default_factory=lambda: {
            "VISUAL": NormalizationMode.MEAN_STD,
            "STATE": NormalizationMode.IDENTITY,
            "ENV": NormalizationMode.MEAN_STD,
            "ACTION": NormalizationMode.MEAN_STD,
        }
    )

    # Smallest standard deviation the normalisation divides by (feature units: rad, m, image intensity in
    # [0, 1]). LeRobot computes std as sqrt(E[x^2] - E[x]^2) in float32, so a joint that never moves gets a
    # std of 0 to 2e-3 instead of 0 and its mean a float32 rounding error; dividing by std + 1e-8 then turns the
    # constant into a large constant target (32 in our card_slide data) that dominates the L1 loss. Used for
    # actions and images (the pipeline) and for the state token (the model).
    normalization_std_floor: float = 1e-3

    # ---- training (the paper: Adam at 1e-4; None: the size's, 1e-4 at paper, 1e-3 at cpu)
    optimizer_lr: float | None = None
    optimizer_weight_decay: float = 0.0
    # The preset optimizer (``sata_adam``, FusedAdamConfig) with torch's fused Adam kernel: None where the device
    # has one (CPU, CUDA), False for the Python loop (LeRobot's ``adam``). Speed only.
    optimizer_fused: bool | None = None
    # Learning-rate schedule of the preset: "constant" (the paper's Adam at 1e-4, no schedule) or "cosine"
    # (``sata_cosine``: ``lr_warmup_steps`` of linear warm-up, then a half cosine to ``lr_final`` at the run's
    # last step). A constant lr leaves success swinging between checkpoints 1,500 steps apart while the loss is
    # flat (docs/results.md, session 18); decaying it is the usual remedy. None: the size's ("constant" with no
    # warm-up at paper; "cosine" after 500 warm-up steps at cpu, where a constant lr underfits: session 24).
    lr_schedule: str | None = None
    lr_warmup_steps: int | None = None
    lr_final: float = 1e-5
    # Exponential moving average of the weights for inference (diffusion_policy keeps one, decay up to 0.9999):
    # 0 = off; e.g. 0.999 averages over about the last 1,000 steps. Warm-up: min(ema_decay, (1+n)/(10+n)).
    ema_decay: float = 0.0

    def __post_init__(self) -> None:
        super().__post_init__()
        try:
            self._resolve_presets_and_check()
        except ValueError as e:  # a SataConfigError, whatever raised it (see that class for why)
            raise SataConfigError(str(e)) from None

    def _resolve_presets_and_check(self) -> None:
        """Fills the None fields from the method and size presets, then checks every field."""
        _choose("method", self.method, tuple(METHODS))
        _choose("size", self.size, tuple(SIZES))
        for preset in (METHODS[self.method], SIZES[self.size]):
            for name, value in preset.items():
                if getattr(self, name) is None:
                    setattr(self, name, value)
        # Fields a method does not use get a harmless default.
        for name, default in (("pose_encoding", "fourier"), ("fusion", "film"), ("anchor_frame", "hand"),
                              ("use_cameras", True), ("use_environment_state", False)):  # fmt: skip
            if getattr(self, name) is None:
                setattr(self, name, default)
        if self.camera_shift_px is None:
            self.camera_shift_px = 0
        if self.camera_shift_px < 0:
            raise ValueError(f"camera_shift_px={self.camera_shift_px}: expected >= 0")
        _choose("tactile_mode", self.tactile_mode, TACTILE_MODES)
        _choose("pose_usage", self.pose_usage, POSE_USAGES)
        _choose("pose_encoding", self.pose_encoding, POSE_ENCODINGS)
        _choose("fusion", self.fusion, FUSIONS)
        _choose("anchor_frame", self.anchor_frame, ANCHOR_FRAMES)
        _choose("backbone", self.backbone, BACKBONES)
        _choose("tactile_backbone", self.tactile_backbone, BACKBONES)
        _choose("pose_rotation", self.pose_rotation, ("rotvec", "rot6d"))
        _choose("cpu_dtype", self.cpu_dtype, CPU_DTYPES)
        _choose("lr_schedule", self.lr_schedule, ("constant", "cosine"))
        if not 0 <= self.ema_decay < 1:
            raise ValueError(f"ema_decay={self.ema_decay}: expected 0 (off) or in (0, 1)")
        if self.lr_warmup_steps < 0:
            raise ValueError(f"lr_warmup_steps={self.lr_warmup_steps}: expected >= 0")
        if not 0 < self.lr_final <= self.optimizer_lr:
            raise ValueError(f"lr_final={self.lr_final}: expected in (0, optimizer_lr={self.optimizer_lr}]")
        if self.camera_keypoints < 0:
            raise ValueError(f"camera_keypoints={self.camera_keypoints}: expected 0 (grid tokens) or a count")
        if self.camera_pool < 0:
            raise ValueError(f"camera_pool={self.camera_pool}: expected 0 (no pooling) or a positive side")
        if self.tactile_mode == "none" and self.pose_usage != "none":
            raise ValueError(f"pose_usage={self.pose_usage!r} needs tactile sensors, but tactile_mode is 'none'")
        if self.dim_model % self.n_heads:
            raise ValueError(f"dim_model ({self.dim_model}) must be a multiple of n_heads ({self.n_heads})")
        if self.n_action_steps > self.chunk_size:
            raise ValueError(f"n_action_steps ({self.n_action_steps}) exceeds chunk_size ({self.chunk_size})")
        if self.temporal_ensemble_coeff is not None and self.n_action_steps != 1:
            raise ValueError("temporal ensembling queries the policy every step: set n_action_steps=1")
        if not self.normalization_std_floor > 0:
            raise ValueError(f"normalization_std_floor={self.normalization_std_floor}: expected a positive number")
        if not self.aux_state_weight >= 0:
            raise ValueError(f"aux_state_weight={self.aux_state_weight}: expected >= 0 (0: no auxiliary loss)")
        if self.state_estimate_dims is not None:
            if self.use_environment_state:
                raise ValueError("state_estimate_dims estimates the environment-state token that "
                                 "use_environment_state=true reads: choose one")  # fmt: skip
            inputs = list(self.state_estimate_inputs)
            unknown = [i for i in inputs if i not in STATE_ESTIMATE_INPUTS]
            if not inputs or unknown or len(set(inputs)) != len(inputs):
                raise ValueError(f"state_estimate_inputs={inputs}: expected distinct names from "
                                 f"{list(STATE_ESTIMATE_INPUTS)}")  # fmt: skip
            if "cameras" in inputs and not self.use_cameras:
                raise ValueError("state_estimate_dims reads the estimate from the cameras, but use_cameras is false")
            if "tactile" in inputs and self.tactile_mode != "tokens":
                raise ValueError(f"state_estimate_inputs reads the tactile tokens, but method {self.method!r} has "
                                 f"tactile_mode={self.tactile_mode!r} (expected 'tokens')")  # fmt: skip
            if not self.state_estimate_weight >= 0:
                raise ValueError(f"state_estimate_weight={self.state_estimate_weight}: expected >= 0")
        if self.n_obs_steps != 1:
            raise ValueError(f"n_obs_steps={self.n_obs_steps}: only the current observation is supported")

    # ---- features
    @property
    def resolved_urdf(self) -> str:
        """``urdf`` with "sata:auto" resolved from the input features."""
        if self.urdf != "sata:auto":
            return self.urdf
        from sata.robot import robot_names

        state = self.robot_state_feature
        two_arms = state is not None and state.shape[0] == len(robot_names("bimanual").joints)
        prefix = self.tactile_key_prefix
        two_arms |= any(k.startswith((prefix + "left_", prefix + "right_")) for k in self.image_features)
        return "sata:bimanual" if two_arms else "sata:right"

    @property
    def tactile_features(self) -> dict[str, str]:
        """Tactile image key -> sensor link, in a fixed order (the order of the tactile tokens)."""
        if self.tactile_mode == "none":
            return {}
        if self.tactile_links:
            return dict(self.tactile_links)
        keys = [k for k in self.image_features if k.startswith(self.tactile_key_prefix)]
        return {k: k[len(self.tactile_key_prefix) :] + "_tactile" for k in sorted(keys)}

    @property
    def camera_features(self) -> list[str]:
        """Image keys that are cameras: every visual input that is not a tactile image (none if not use_cameras)."""
        if not self.use_cameras:
            return []
        tactile = set(self.tactile_links) | {k for k in self.image_features if k.startswith(self.tactile_key_prefix)}
        return [k for k in self.image_features if k not in tactile]

    def validate_features(self) -> None:
        if self.robot_state_feature is None:
            raise ValueError(
                f"SaTA needs 'observation.state' (joint positions); the inputs are: {sorted(self.input_features)}"
            )
        for name in ("environment_state_dims", "aux_state_dims", "state_estimate_dims"):  # environment_state indices
            dims = getattr(self, name)
            if dims is not None and self.env_state_feature is not None:
                width = self.env_state_feature.shape[0]
                dims = list(dims)
                if not dims or any(not 0 <= d < width for d in dims) or len(set(dims)) != len(dims):
                    raise ValueError(f"{name} {dims}: expected distinct indices in [0, {width}) of "
                                     f"'observation.environment_state' (width {width})")  # fmt: skip
        if self.aux_state_weight and self.env_state_feature is None:
            raise ValueError(
                f"aux_state_weight={self.aux_state_weight} predicts 'observation.environment_state' (record it with "
                f"`sata collect --privileged-state`); the inputs are: {sorted(self.input_features)}"
            )
        if self.state_estimate_dims is not None and self.env_state_feature is None:
            raise ValueError(
                f"state_estimate_dims={list(self.state_estimate_dims)} learns to estimate "
                "'observation.environment_state' (record it with `sata collect --privileged-state`); the inputs "
                f"are: {sorted(self.input_features)}"
            )
        if self.use_environment_state and self.env_state_feature is None:
            raise ValueError(
                f"method {self.method!r} reads 'observation.environment_state' (record it with `sata collect "
                f"--privileged-state`); the inputs are: {sorted(self.input_features)}"
            )
        if not self.camera_features and not self.tactile_features and not self.use_environment_state:
            raise ValueError(f"SaTA needs a camera or a tactile image; the inputs are: {sorted(self.input_features)}")
        for key in self.tactile_links:
            if key not in self.input_features:
                raise ValueError(
                    f"tactile image {key!r} is not an input; the inputs are: {sorted(self.input_features)}"
                )
        if self.tactile_mode != "none" and not self.tactile_features:
            raise ValueError(
                f"method {self.method!r} needs tactile images (keys starting with {self.tactile_key_prefix!r} or "
                f"named in tactile_links); the inputs are: {sorted(self.input_features)}"
            )
        for key, ft in self.input_features.items():
            if ft.type is FeatureType.VISUAL and len(ft.shape) != 3:
                raise ValueError(f"image {key!r} has shape {ft.shape}; expected (C, H, W)")

    def get_optimizer_preset(self) -> AdamConfig:
        return FusedAdamConfig(lr=self.optimizer_lr, weight_decay=self.optimizer_weight_decay,
                               fused=self.optimizer_fused)  # fmt: skip

    def get_scheduler_preset(self) -> CosineToFinalSchedulerConfig | None:
        if self.lr_schedule == "constant":
            return None
        return CosineToFinalSchedulerConfig(num_warmup_steps=self.lr_warmup_steps, peak_lr=self.optimizer_lr,
                                            final_lr=self.lr_final)  # fmt: skip

    @property
    def observation_delta_indices(self) -> None:
        return None

    @property
    def action_delta_indices(self) -> list[int]:
        return list(range(self.chunk_size))

    @property
    def reward_delta_indices(self) -> None:
        return None

    def preset_fields(self) -> dict[str, object]:
        """The resolved representation and size fields, for tables and logs."""
        names = set().union(*METHODS.values(), *SIZES.values())
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name in names}
