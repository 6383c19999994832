"""DART-style demonstrations (Laskey et al., 2017, "DART: Noise Injection for Robust Imitation Learning"): the
expert's clean action is recorded as the label, but the environment runs it with noise added, so the recorded
states leave the expert's own path and the labels show how the expert comes back from there.

Why (docs/results.md, session 23): rung 0 on ``usb_mate``'s varied postures fits its demonstrations to a
fraction of a millimetre a step but fails even from their own initial states in closed loop: the clean
demonstrations never show a state a little off their path, so the policy's small errors compound with nothing
learned to undo them.

The noise is an Ornstein-Uhlenbeck process on each arm's six joints (``arm_x``, ``arm_y``, ``arm_z`` in m,
``arm_yaw``, ``arm_pitch``, ``arm_roll`` in rad; fingers are left alone so the grasp holds), with standard
deviations ``noise_m`` and ``noise_rad`` and time constant ``tau_s``: per-step white noise would be filtered away
by the joints' position servos. The expert is *not* resynchronised to the noisy command: it keeps its own clean
command and re-reads the (perturbed) world every step, so each label is where the arm should be commanded from
the state the noise put it in (the correction), not the noisy command carried forward (which would teach the
policy to follow the noise).

In the phases named by ``quiet_phases`` (the expert's ``phase`` attribute, e.g. ``usb_mate``'s ``insert``) the
noise decays to zero with the same time constant: a phase whose entry test asks for sub-millimetre alignment
could otherwise never be entered, and the recorded states then show the arm coming back onto the clean path."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

ARM_M = ("arm_x", "arm_y", "arm_z")
ARM_RAD = ("arm_yaw", "arm_pitch", "arm_roll")


@dataclass(frozen=True)
class DartNoise:
    noise_m: float  # std of the arm's translation-joint noise (m)
    noise_rad: float  # std of the arm's rotation-joint noise (rad)
    tau_s: float = 0.3  # the noise's correlation time (s)
    quiet_phases: tuple[str, ...] = ()  # expert phases in which the noise decays to zero

    def __post_init__(self):
        if self.noise_m < 0 or self.noise_rad < 0 or self.tau_s <= 0:
            raise ValueError(f"DART noise: need noise_m >= 0, noise_rad >= 0 and tau_s > 0, got {self}")

    def to_json(self) -> dict:
        return {**asdict(self), "quiet_phases": list(self.quiet_phases)}

    @classmethod
    def from_json(cls, d: dict) -> DartNoise:
        return cls(**{**d, "quiet_phases": tuple(d.get("quiet_phases", ()))})


class DartExpert:
    """What ``sata.data.collect.rollout`` drives: ``act(obs)`` is the expert's clean action (the label that is
    recorded), ``execute(obs, label)`` the label plus the arm noise (what the environment runs)."""

    def __init__(self, env, expert, noise: DartNoise):
        self.env = env.unwrapped if hasattr(env, "unwrapped") else env
        self.expert, self.noise = expert, noise
        names = list(self.env.joint_names)  # e.g. "left_arm_x": each arm's joints end in the arm's joint names
        self._idx = np.array([i for i, n in enumerate(names) if n.endswith(ARM_M + ARM_RAD)], dtype=int)
        if not len(self._idx):
            raise ValueError(f"DART noise: no arm joint (a name ending in one of {ARM_M + ARM_RAD}) in the "
                             f"environment's joints {names}")  # fmt: skip
        # (n_perturbed,) the std of each perturbed joint: metres for translations, radians for rotations
        self._std = np.array([noise.noise_m if names[i].endswith(ARM_M) else noise.noise_rad for i in self._idx])
        self._a = min(1.0, self.env.dt_s / noise.tau_s)  # the OU step's decay per control step

    def reset(self) -> None:
        self.expert.reset()
        if self.noise.quiet_phases and not hasattr(self.expert, "phase"):
            raise ValueError(f"DART noise with quiet_phases {list(self.noise.quiet_phases)} needs an expert with a "
                             f"'phase'; {type(self.expert).__name__} has none")  # fmt: skip
        seed = self.env.episode_seed
        # The episode's seed with a salt of its own (the experts' demonstrator noise uses 7), so the noise is
        # reproducible per episode and independent of every other draw.
        self.rng = np.random.default_rng([0 if seed is None else seed, 29])
        # Started from its stationary distribution, so the first steps are perturbed as much as the rest.
        self._n = self._std * self.rng.standard_normal(len(self._idx))

    def act(self, obs: dict) -> np.ndarray:
        return np.asarray(self.expert.act(obs), dtype=np.float32)

    def execute(self, obs: dict, label: np.ndarray) -> np.ndarray:
        a = self._a
        quiet = getattr(self.expert, "phase", None) in self.noise.quiet_phases
        # x' = (1 - a) x + sqrt(2a - a^2) std w keeps std stationary; in a quiet phase the drive is off and x decays.
        drive = 0.0 if quiet else np.sqrt(2 * a - a * a)
        self._n = (1 - a) * self._n + drive * self._std * self.rng.standard_normal(len(self._idx))
        action = np.array(label, dtype=np.float64)
        action[self._idx] += self._n  # (6 * arms,) joints perturbed, fingers as labelled
        return np.clip(action, self.env.joint_low, self.env.joint_high).astype(np.float32)
