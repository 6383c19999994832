"""``sata eval``: roll a trained LeRobot policy out in a simulated task on evaluation seeds.

Any LeRobot policy checkpoint works (a ``pretrained_model`` folder with ``config.json``, the safetensors weights
and the processors): ours (``type: sata``) or stock ones (ACT, Diffusion Policy, ...). The observation is the
task's (``docs/envs.md``): images (H, W, 3) uint8 become (1, 3, H, W) float in [0, 1] as LeRobot's datasets
give them, the state (1, J) float32, plus the task string; the policy's own preprocessor (normalisation) and
postprocessor (unnormalisation) are loaded from the checkpoint, exactly as ``lerobot-eval`` does.

Episodes run on evaluation seeds (``sata.data.seeds.evaluation_seeds``, disjoint from every collection seed),
spread over worker processes (one policy and one environment each). The result has success rate (SR),
first-contact success rate (FC) and mean completion time over successes, each with a 95% interval
(``sata.eval.stats``), and per-episode records; videos (cameras + tactile images) of the first episodes.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import time
from pathlib import Path
from typing import Any

import numpy as np
from lerobot.utils.constants import OBS_ENV_STATE as ENV_STATE_KEY

from sata.eval.stats import summarize


def resolve_checkpoint(path: str | Path) -> Path:
    """A ``pretrained_model`` folder from itself, a training output dir (its last checkpoint) or a step folder."""
    p = Path(path)
    candidates = [p, p / "pretrained_model", p / "checkpoints" / "last" / "pretrained_model"]
    for c in candidates:
        if (c / "config.json").is_file():
            return c
    raise FileNotFoundError(f"no LeRobot policy checkpoint (a folder with config.json) at {p}; looked in: "
                            + ", ".join(str(c) for c in candidates))  # fmt: skip


def check_checkpoint(path: str | Path, task: str, env_overrides: dict | None = None) -> list[str]:
    """Checks a checkpoint before any rollout; returns warnings, raises for what cannot work.

    Raises ``FileNotFoundError`` (no checkpoint there), ``ValueError`` naming the file for a ``config.json`` that
    is not JSON or weights that are not a readable safetensors file, ``UnsafeCheckpointError`` for processor
    files that name code (``sata.utils.safe_checkpoint``), and ``ValueError`` listing every input the policy
    reads that the task's observation lacks or gives with another shape. Warns when ``train_config.json``
    records a dataset of another task (or another head camera) than the one evaluated."""
    from safetensors import safe_open

    from sata.envs import make
    from sata.utils.safe_checkpoint import check_processor_files

    path = resolve_checkpoint(path)
    check_processor_files(path)
    try:
        config = json.loads((path / "config.json").read_text())
        features = config["input_features"]
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise ValueError(f"{path / 'config.json'}: not a LeRobot policy config ({type(e).__name__}: {e})") from e
    weights = path / "model.safetensors"
    try:
        with safe_open(str(weights), framework="pt") as f:
            f.keys()
    except Exception as e:  # safetensors raises its own error types for a truncated or corrupt header
        raise ValueError(f"{weights}: not a readable safetensors file ({type(e).__name__}: {e})") from e
    overrides = dict(env_overrides or {})
    if ENV_STATE_KEY in features:
        overrides.setdefault("privileged_state", True)
    env = make(task, **overrides)
    space = env.observation_space
    problems = []
    for key, feature in features.items():
        want = tuple(feature.get("shape", ()))
        if key not in space.spaces:
            problems.append(f"{key} (not observed by {task})")
            continue
        have = tuple(space[key].shape)
        if len(have) == 3 and space[key].dtype == np.uint8:
            have = (have[2], have[0], have[1])  # (H, W, C) image -> (C, H, W) as the policy reads it
        if have != want:
            problems.append(f"{key}: the policy expects shape {want}, {task} gives {have}")
    env.close()
    if problems:
        raise ValueError(f"{path}: the policy does not fit {task}'s observations: " + "; ".join(problems)
                         + f". {task} observes: {', '.join(space.spaces)}")  # fmt: skip
    warnings = []
    try:
        train = json.loads((path / "train_config.json").read_text())
        root = Path(train["dataset"]["root"])
        meta = json.loads((root / "meta" / "sata.json").read_text())
    except (OSError, ValueError, KeyError, TypeError):
        meta = None
    if meta is not None:
        if meta.get("task") not in (None, task):
            warnings.append(
                f"the checkpoint was trained on a dataset of {meta['task']!r} ({root}), evaluated on {task!r}"
            )
        else:
            env_meta = meta.get("env") if isinstance(meta.get("env"), dict) else {}
            recorded = env_meta.get("task_config", {})
            revision = env_meta.get("scene_revision", 1)  # datasets recorded before the field: revision 1
            if revision != env.scene_revision:
                warnings.append(
                    f"the training dataset ({root}) was recorded in {task}'s scene revision {revision}, "
                    f"evaluated in revision {env.scene_revision}: its images differ (docs/envs.md)"
                )
            camera = getattr(env.config, "head_camera", None)
            if camera is not None and recorded.get("head_camera", "palm") != camera:
                warnings.append(f"the training dataset ({root}) was recorded with head_camera="
                                f"{recorded.get('head_camera', 'palm')!r}, evaluated with {camera!r}")  # fmt: skip
            evaluated = env.config.to_json_dict()
            differ = config_differences(recorded, evaluated)
            if differ:
                recorded_as = ", ".join(f"{k}={json.dumps(recorded[k])}" for k in differ)
                evaluated_as = ", ".join(f"{k}={json.dumps(evaluated[k])}" for k in differ)
                flags = " ".join(f"--env {k}={json.dumps(recorded[k])}" for k in differ)
                warnings.append(f"the training dataset ({root}) was recorded with {recorded_as}, evaluated with "
                                f"{evaluated_as}; `sata eval {flags}` evaluates where it was trained")
    return warnings


# Task-config fields that may differ between a dataset and its evaluation without changing the task: the
# observation of the privileged state (the policy's inputs decide it), the collector's hold after success, the
# time limit, the head camera (warned about on its own above, datasets older than the field included), and
# where card_slide's experts press (what the demonstrations show, not the task a policy is evaluated on).
_EVAL_MAY_DIFFER = frozenset({"privileged_state", "hold_after_success_s", "episode_s", "head_camera",
                              "press_offset_m"})  # fmt: skip


def config_differences(recorded: dict, evaluated: dict) -> list[str]:
    """The top-level task-config fields recorded in a dataset's ``meta/sata.json`` (``task_config``) whose value
    differs from the evaluation environment's (``TaskConfig.to_json_dict()``; e.g. ``fan_offset_deg`` 0 in
    training, 8 in evaluation), skipping the fields an evaluation may change freely and fields the dataset does
    not record (older ones)."""
    return [k for k, v in recorded.items()
            if k in evaluated and k not in _EVAL_MAY_DIFFER and evaluated[k] != v]  # fmt: skip


INFERENCE_KEYS = ("n_action_steps", "temporal_ensemble_coeff")
"""Inference settings ``sata eval`` may override on a checkpoint (the weights are unchanged)."""


def inference_settings(n_action_steps: int | None = None, temporal_ensemble_coeff: float | None = None) -> dict:
    """Validated overrides of a checkpoint's inference: ``n_action_steps`` actions of each predicted chunk run
    open loop before the next query; ``temporal_ensemble_coeff`` (ACT's m) queries every step and averages the
    overlapping chunks with weights exp(-m i) (it implies ``n_action_steps`` = 1)."""
    out: dict = {}
    if temporal_ensemble_coeff is not None:
        if n_action_steps not in (None, 1):
            raise ValueError(f"temporal ensembling queries every step: n_action_steps must be 1, got {n_action_steps}")
        out = {"n_action_steps": 1, "temporal_ensemble_coeff": float(temporal_ensemble_coeff)}
    elif n_action_steps is not None:
        if n_action_steps < 1:
            raise ValueError(f"n_action_steps must be >= 1, got {n_action_steps}")
        out = {"n_action_steps": int(n_action_steps), "temporal_ensemble_coeff": None}
    return out


def load_policy(path: str | Path, device: str = "cpu", inference: dict | None = None):
    """(policy, preprocessor, postprocessor) of a LeRobot checkpoint; weights load from safetensors.
    ``inference`` (``inference_settings``) overrides how many actions of a chunk run before the next query."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors

    import lerobot_policy_sata  # noqa: F401  (registers the sata policy type with LeRobot)
    from sata.utils.safe_checkpoint import check_processor_files

    path = resolve_checkpoint(path)
    check_processor_files(path)  # before LeRobot imports any class the processor files name
    config = PreTrainedConfig.from_pretrained(path)
    config.device = device
    for key, value in (inference or {}).items():
        if not hasattr(config, key):
            raise ValueError(f"{type(config).__name__} has no inference setting {key!r}")
        if key == "n_action_steps" and value > getattr(config, "chunk_size", value):
            raise ValueError(f"n_action_steps={value} exceeds the checkpoint's chunk_size={config.chunk_size}")
        setattr(config, key, value)
    policy = get_policy_class(config.type).from_pretrained(path, config=config)
    policy.eval()
    overrides = {"device_processor": {"device": device}}
    pre, post = make_pre_post_processors(config, pretrained_path=str(path), preprocessor_overrides=overrides)
    return policy, pre, post


def to_policy_batch(obs: dict[str, np.ndarray], task: str, image_keys=None) -> dict[str, Any]:
    """One environment observation -> a LeRobot batch of one: images (1, 3, H, W) float in [0, 1]."""
    import torch

    batch: dict[str, Any] = {}
    for key, value in obs.items():
        t = torch.from_numpy(np.ascontiguousarray(value))
        is_image = value.dtype == np.uint8 and value.ndim == 3
        t = t.permute(2, 0, 1).float().div_(255.0) if is_image else t.float()  # (H, W, 3) -> (3, H, W)
        batch[key] = t.unsqueeze(0)  # (1, ...)
    batch["task"] = [task]
    return batch


def blank_tactile_images(env, links: list[str] | None) -> dict[str, np.ndarray]:
    """The no-contact reading of the named tactile pads (all of them for an empty list; none for ``None``):
    observation key -> the (rows, cols, 3) uint8 image the pad shows when nothing touches it (depth 0, shear 0),
    encoded at the dataset's fixed scales. Unknown links are refused with the task's sensor links listed."""
    from sata.envs.base import tactile_key
    from sata.sim.tactile import encode_tactile

    if links is None:
        return {}
    blank: dict[str, np.ndarray] = {}
    for link in _named(env, "tactile sensor link", "sensor links", links, list(env.sensor_links)):
        key = tactile_key(link)
        rows, cols, _ = env.observation_space[key].shape
        blank[key] = encode_tactile(np.zeros((3, rows, cols), np.float32))  # (3, R, C) -> (R, C, 3) uint8
    return blank


def image_mean_rgb(pre, key: str) -> np.ndarray | None:
    """The per-channel mean (3,) in [0, 1] that the checkpoint's normaliser subtracts from image ``key`` (with
    LeRobot's default ``use_imagenet_stats``, ImageNet's mean colour; else the training dataset's), or None when
    the preprocessor does not normalise that key by mean and std."""
    for step in getattr(pre, "steps", []):  # LeRobot's NormalizerProcessorStep has stats, features, norm_map
        stats = (getattr(step, "stats", None) or {}).get(key, {})
        feature = (getattr(step, "features", None) or {}).get(key)
        mode = (getattr(step, "norm_map", None) or {}).get(getattr(feature, "type", None))
        if "mean" in stats and str(getattr(mode, "value", mode)) == "MEAN_STD":
            mean = np.asarray(stats["mean"].cpu() if hasattr(stats["mean"], "cpu") else stats["mean"], np.float64)
            mean = mean.reshape(-1)  # (3, 1, 1) -> (3,)
            return mean if mean.size == 3 else None
    return None


def _named(env, kind: str, listed: str, names: list[str], known: list[str]) -> list[str]:
    """``names`` (every known one for an empty list), each checked against ``known``: an unknown ``kind`` is
    refused with the task's ``listed`` (e.g. "cameras") named."""
    unknown = [n for n in names if n not in known]
    if unknown:
        raise ValueError(f"unknown {kind}(s) {', '.join(map(repr, unknown))} for task {env.name!r}; its {listed}: "
                         f"{', '.join(known) or '(none)'}")  # fmt: skip
    return list(names) or known


def blank_camera_images(env, cameras: list[str] | None, pre=None) -> dict[str, np.ndarray]:
    """A sensor ablation for the cameras: observation key -> the (H, W, 3) uint8 image the policy is given in
    place of the named cameras' (all of them for an empty list; none for ``None``), one uniform colour that
    carries no information: the checkpoint's normalisation mean (so the normalised input is 0 to within half a
    code step) where the preprocessor ``pre`` normalises by mean and std, mid-grey (128) otherwise. Unknown
    cameras are refused with the task's cameras listed."""
    if cameras is None:
        return {}
    blank: dict[str, np.ndarray] = {}
    for cam in _named(env, "camera", "cameras", cameras, list(env.config.cameras)):
        key = f"observation.images.{cam}"
        h, w, _ = env.observation_space[key].shape
        mean = image_mean_rgb(pre, key) if pre is not None else None
        rgb = np.full(3, 128, np.uint8) if mean is None else np.clip(np.rint(mean * 255.0), 0, 255).astype(np.uint8)
        blank[key] = np.broadcast_to(rgb, (h, w, 3)).copy()  # (3,) -> (H, W, 3)
    return blank


def _episodes(args: tuple) -> list[dict]:
    (policy_path, task, seeds, device, video_dir, video_seeds, overrides, inference, progress_path, blank,
     blank_cams) = args
    import torch

    import sata  # noqa: F401  (MUJOCO_GL before mujoco)
    from sata.envs import make

    torch.set_num_threads(1)
    policy, pre, post = load_policy(policy_path, device, inference)
    overrides = dict(overrides or {})
    if ENV_STATE_KEY in policy.config.input_features:  # a policy that reads the privileged state (rung 0)
        overrides.setdefault("privileged_state", True)
    env = make(task, **overrides)
    blank_images = blank_tactile_images(env, blank)  # a sensor ablation: these pads always read "no contact"
    blank_images.update(blank_camera_images(env, blank_cams, pre))  # these cameras show one uniform colour
    records = []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        policy.reset()
        frames = [] if seed in video_seeds else None
        done, t0 = False, time.perf_counter()
        while not done:
            seen = {**obs, **blank_images}  # what the policy is given (the env and the videos keep the truth)
            with torch.inference_mode():
                action = post(policy.select_action(pre(to_policy_batch(seen, env.task_description))))
            action = action.reshape(-1).cpu().numpy().astype(np.float32)
            if frames is not None:
                from sata.viz.video import video_frame

                frames.append(video_frame(env, obs))
            obs, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
        record = {"seed": seed, "wall_s": time.perf_counter() - t0}
        record.update({k: info[k] for k in ("is_success", "first_contact_success", "completion_time_s", "end_event",
                                            "first_contact_time_s", "time_s", "progress")})  # fmt: skip
        record["end_state"] = env.end_state()  # why it ended, for the failure analysis (not observed)
        if frames is not None:
            from sata.viz.video import video_frame, write_video

            frames.append(video_frame(env, obs))
            out = Path(video_dir) / f"{task}_seed{seed}.mp4"
            write_video(frames, out, env.fps)
            record["video"] = str(out)
        records.append(record)
        if progress_path is not None:
            from sata.eval.progress import append

            append(progress_path, record)
    env.close()
    return records


def evaluate(
    policy_path: str | Path,
    task: str,
    episodes: int,
    *,
    workers: int = 1,
    seed_start: int = 0,
    video_dir: str | Path | None = None,
    n_videos: int = 3,
    device: str = "cpu",
    env_overrides: dict | None = None,
    inference: dict | None = None,
    seed_range: str = "evaluation",
    progress_path: str | Path | None = None,
    blank_tactile: list[str] | None = None,
    blank_cameras: list[str] | None = None,
) -> dict:
    """Rolls the policy out on ``episodes`` evaluation seeds; returns the summary and per-episode records.
    ``inference``: ``inference_settings(...)`` overrides of the checkpoint's chunk execution. ``seed_range``
    "collection" rolls out on the collection seeds instead (the initial states demonstrations are recorded
    from): a diagnostic of how well a policy reproduces its own training episodes, never a result; "validation"
    rolls out on the validation seeds, which choose among a run's checkpoints (``sata.eval.select``) and so are
    never the seeds of a reported result.
    ``progress_path``: a JSON-lines file that keeps each finished episode (``sata.eval.progress``); episodes
    already in it for the same checkpoint, seeds and settings are not run again (``resumed_episodes``). The
    caller removes it once the result is written. ``blank_tactile``: a sensor ablation, the tactile links whose
    images the policy is given as the no-contact reading every step (an empty list: every pad), to measure
    what touch contributes in closed loop; ``None`` (default) gives the policy every reading. ``blank_cameras``:
    the same for cameras (``blank_camera_images``: a uniform image of the normalisation's mean colour), to
    measure what vision contributes; both may be given."""
    from sata.data.seeds import collection_seeds, evaluation_seeds, validation_seeds
    from sata.envs import task_class

    task_class(task)  # an unknown task lists the known ones
    ranges = {"evaluation": evaluation_seeds, "collection": collection_seeds, "validation": validation_seeds}
    if seed_range not in ranges:
        raise ValueError(f"unknown seed_range {seed_range!r}; known: {', '.join(ranges)}")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if blank_tactile is not None or blank_cameras is not None:  # unknown names fail here, before any worker
        from sata.envs import make

        blank_tactile = None if blank_tactile is None else list(blank_tactile)
        blank_cameras = None if blank_cameras is None else list(blank_cameras)
        probe = make(task, **(env_overrides or {}))
        try:
            blank_tactile_images(probe, blank_tactile)
            blank_camera_images(probe, blank_cameras)
        finally:
            probe.close()
    warnings = check_checkpoint(policy_path, task, env_overrides)
    path = resolve_checkpoint(policy_path)
    config = json.loads((path / "config.json").read_text())
    seeds = ranges[seed_range](episodes, start=seed_start)
    video_seeds = set(seeds[:n_videos]) if video_dir is not None else set()
    inference = inference or {}
    done: dict[int, dict] = {}
    if progress_path is not None:
        from sata.eval import progress

        progress_path = Path(progress_path)
        key = progress.evaluation_key(path, task, seeds, seed_range, env_overrides, inference, blank_tactile,
                                      blank_cameras)
        done, note = progress.resume(progress_path, key)
        warnings += [note] if note else []
    todo = [s for s in seeds if s not in done]
    workers = max(1, min(workers, len(todo)))
    jobs = [(str(path), task, todo[i::workers], device, video_dir, video_seeds, env_overrides, inference,
             None if progress_path is None else str(progress_path), blank_tactile, blank_cameras)
            for i in range(workers)]  # fmt: skip
    t0 = time.perf_counter()
    if not todo:
        parts = []
    elif workers == 1:
        parts = [_episodes(jobs[0])]
    else:
        with mp.get_context("spawn").Pool(workers) as pool:
            parts = pool.map(_episodes, jobs)
    records = sorted([*done.values(), *(r for p in parts for r in p)], key=lambda r: r["seed"])
    return {
        "task": task,
        "policy_path": str(path),
        "policy_type": config.get("type"),
        "policy_method": config.get("method"),
        "episodes": len(records),
        "seeds": [seeds[0], seeds[-1]] if seeds else [],
        "seed_range": seed_range,
        "env_overrides": env_overrides or {},
        "inference": {k: inference.get(k, config.get(k)) for k in INFERENCE_KEYS},
        "blank_tactile": blank_tactile,
        "blank_cameras": blank_cameras,
        "wall_s": time.perf_counter() - t0,
        "resumed_episodes": len(done),
        "warnings": warnings,
        **summarize(records),
        "episode_records": records,
    }


def format_summary(result: dict) -> str:
    lo, hi = result["success_rate_ci"]
    flo, fhi = result["first_contact_success_rate_ci"]
    t = result["completion_time_s"]
    time_s = "-" if t != t else f"{t:.2f} s"
    return (f"{result['task']} ({result['policy_type']}"
            + (f"/{result['policy_method']}" if result.get("policy_method") else "") + f"), {result['episodes']} "
            f"episodes: SR {result['success_rate']:.2f} [{lo:.2f}, {hi:.2f}]  FC "
            f"{result['first_contact_success_rate']:.2f} [{flo:.2f}, {fhi:.2f}]  time {time_s}"
            + (f"  progress {result['progress']:.2f}" if "progress" in result else "")
            + (f"  [inference {_inference_text(result['inference'])}]" if result.get("inference") else "")
            + ("  [collection seeds: a diagnostic]" if result.get("seed_range") == "collection" else "")
            + ("  [validation seeds]" if result.get("seed_range") == "validation" else "")
            + (f"  [tactile blanked: {', '.join(result['blank_tactile']) or 'every pad'}]"
               if result.get("blank_tactile") is not None else "")
            + (f"  [cameras blanked: {', '.join(result['blank_cameras']) or 'every camera'}]"
               if result.get("blank_cameras") is not None else ""))  # fmt: skip


def _inference_text(inference: dict) -> str:
    m = inference.get("temporal_ensemble_coeff")
    return f"temporal ensembling {m:g}" if m is not None else f"{inference.get('n_action_steps')} actions per query"
