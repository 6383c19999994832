"""DAgger (Ross, Gordon and Bagnell, 2011): roll a learned policy out, label every state it visits with the
privileged expert, and add those episodes to a copy of the demonstrations it learned from.

Demonstrations only show the expert's own states; a learner that drifts a few millimetres off them (a plug
pushed against the port's face beside the slot) is in states no demonstration labels, and has never seen a
recovery. A DAgger round records exactly those states, with the action the privileged expert would take from
each: the learner drives (``beta`` = 0; with ``beta`` > 0 each step runs the expert's label with that
probability instead), the expert re-reads the true state every step and, as a labeller, starts from the
learner's last command (``resync``) and backs out of jams (``MateExpert.recover``).

Layout. ``collect_dagger(out, data=BASE, policy=CKPT)`` copies the collection ``BASE`` (its last commit) to
``out`` once, then appends one round's episodes to ``out`` with the machinery of ``sata.data.collect``: each
episode one committed writer session, a rerun resumes the round, the episodes use the collection's next unused
seeds (never evaluation seeds). ``meta/sata.json`` records the base and every round (the policy's path and the
SHA-256 of its weights, ``beta``, the inference settings, the labeller) and each recorded episode's
``source`` ("expert" for the base's, absent in older files) and ``dagger_round``. A later round with another
policy appends to the same ``out`` (aggregated data, as DAgger trains on). Train on ``out`` as on any dataset.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np

from sata.data.collect import (
    SATA_META,
    CollectionMismatchError,
    _jsonable,
    _recover,
    _write_commit,
    clear_stale,
    collection_lock,
    load_collection_metadata,
    publish,
    record_sessions,
    staging_dir,
    verify_collection,
)
from sata.data.seeds import collection_seeds
from sata.utils.io import sha256_file

DAGGER_TASKS = ("usb_mate",)
"""Tasks whose privileged expert can label a learner's states (it has ``resync`` and a recovery mode)."""


class PolicyLearner:
    """A LeRobot checkpoint as the learner: ``learner(obs)`` is the action it commands from ``obs``."""

    def __init__(self, path: str | Path, task_description: str, inference: dict | None = None):
        import torch

        from sata.eval.rollout import load_policy

        torch.set_num_threads(1)
        self.policy, self.pre, self.post = load_policy(path, "cpu", inference)
        self.task_description = task_description

    def reset(self) -> None:
        self.policy.reset()

    def __call__(self, obs: dict) -> np.ndarray:
        import torch

        from sata.eval.rollout import to_policy_batch

        with torch.inference_mode():
            action = self.post(self.policy.select_action(self.pre(to_policy_batch(obs, self.task_description))))
        return action.reshape(-1).cpu().numpy().astype(np.float32)  # (1, A) -> (A,)


def make_labeller(env):
    """The task's privileged expert in labelling mode: no demonstrator noise, phases that follow the state."""
    from sata.data.collect import make_expert_of

    u = env.unwrapped
    expert = make_expert_of(env, "privileged")
    if not hasattr(expert, "resync") or not hasattr(expert, "recover"):
        name = getattr(u, "name", getattr(u, "task", type(u).__name__))
        raise ValueError(f"task {name!r}: its expert cannot label a learner's states (no resync / recovery); "
                         f"DAgger is available for: {', '.join(DAGGER_TASKS)}")  # fmt: skip
    expert.recover = True
    for servo in (getattr(expert, "port", None), getattr(expert, "plug", None), expert):
        if servo is not None and hasattr(servo, "noise_m"):
            servo.noise_m = servo.noise_rad = 0.0  # labels are the expert's intent, not its jitter
    return expert


class DaggerActor:
    """What ``sata.data.collect.rollout`` drives: ``act(obs)`` is the label that is recorded, ``execute(obs,
    label)`` the action the environment runs (the learner's, or with probability ``beta`` the label)."""

    def __init__(self, labeller, learner, beta: float = 0.0, round_index: int = 1):
        if not 0.0 <= beta <= 1.0:
            raise ValueError(f"beta must be in [0, 1] (the probability a step runs the expert's label), got {beta}")
        self.labeller, self.learner, self.beta, self.round_index = labeller, learner, float(beta), round_index
        self.episode_seed: int | None = None

    def reset(self) -> None:
        self.labeller.reset()
        self.learner.reset()
        self._last: np.ndarray | None = None
        seed = 0 if self.episode_seed is None else self.episode_seed
        self.rng = np.random.default_rng([seed, self.round_index, 11])
        self.steps = self.learner_steps = 0
        self.l1 = 0.0  # sum over steps of mean |learner - label| (radians and metres mixed: a diagnostic)

    def act(self, obs: dict) -> np.ndarray:
        if self._last is not None:
            self.labeller.resync(self._last)
        return np.asarray(self.labeller.act(obs), dtype=np.float32)

    def execute(self, obs: dict, label: np.ndarray) -> np.ndarray:
        learned = np.asarray(self.learner(obs), dtype=np.float32)  # queried every step (temporal ensembling)
        self.steps += 1
        self.l1 += float(np.mean(np.abs(learned - label)))
        if self.beta > 0 and self.rng.random() < self.beta:
            action = label
        else:
            action, self.learner_steps = learned, self.learner_steps + 1
        self._last = action
        return action


class RoundSeeds:
    """The seed source of one DAgger round: the collection's next unused seeds, until the round has
    ``episodes`` recorded episodes; every episode is recorded, success or not (the learner's failures are the
    states DAgger is for)."""

    def __init__(self, round_record: dict, actor: DaggerActor):
        self.round, self.actor = round_record, actor

    def recorded(self, state: dict) -> int:
        return sum(1 for e in state["episodes"] if e.get("dagger_round") == self.round["round"])

    def next_seed(self, state: dict, new_eps: list, new_failed: list) -> int | None:
        if self.recorded(state) + len(new_eps) >= self.round["episodes"]:
            return None
        # The next seed no episode of the collection has used (a merged collection's seeds have gaps).
        after = max(state["collection_seeds"], default=state["seed_start"] - 1) + 1
        (seed,) = collection_seeds(1, start=after + len(new_eps) + len(new_failed))
        self.actor.episode_seed = seed
        return seed

    def decide(self, seed: int, info: dict) -> str:
        return "save"

    def annotate(self, seed: int, info: dict) -> dict:
        a = self.actor
        return {"source": "dagger", "dagger_round": self.round["round"], "is_success": bool(info.get("is_success")),
                "learner_steps": a.learner_steps, "label_l1": round(a.l1 / max(a.steps, 1), 6)}  # fmt: skip


def _copy_base(base: Path, out: Path) -> None:
    """``out`` := the collection ``base`` at its last commit, with a ``dagger`` record (written atomically)."""
    state = load_collection_metadata(base)
    verify_collection(base, state)
    staging = staging_dir(out, f"creating-{os.getpid()}")
    if staging.exists():
        shutil.rmtree(staging)
    shutil.copytree(base, staging, ignore=shutil.ignore_patterns(".sata-incoming-*"))
    _recover(staging, state)  # drops anything the base's last commit does not list
    for e in state["episodes"]:
        e.setdefault("source", "expert")
    state["dagger"] = {"base": str(base), "base_commit": state["commit"]["id"], "rounds": []}
    _write_commit(staging, state)
    publish(staging, out)


def collect_dagger(
    out_dir: str | Path,
    episodes: int,
    *,
    data: str | Path | None = None,
    policy: str | Path | None = None,
    learner=None,
    beta: float = 0.0,
    inference: dict | None = None,
    env_factory=None,
    progress: bool = True,
) -> Path:
    """One DAgger round: ``episodes`` learner episodes, labelled by the privileged expert, appended to ``out_dir``
    (created from the collection ``data`` the first time). ``policy`` is the learner's checkpoint (or give a
    ``learner`` object with ``reset()`` and ``__call__(obs)``, then the round is keyed by its ``name``).
    Rerunning the same call resumes the round; a call with another policy (or ``beta``, inference) starts the
    next round. ``env_factory(task, task_config)`` builds the env (default: the task's env with the recorded
    config, ``TaskConfig.from_json_dict``). Returns
    ``out_dir``."""
    from tqdm import tqdm

    from sata.data.collect import features_from_env

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if (policy is None) == (learner is None):
        raise ValueError("give the learner as policy (a checkpoint) or learner (an object), exactly one")
    out = Path(out_dir)
    with collection_lock(out):
        clear_stale(out)
        if not (out / SATA_META).exists():
            if data is None:
                raise CollectionMismatchError(f"{out} holds no collection yet: give data (the demonstrations to "
                                              "start from)")  # fmt: skip
            base = Path(data)
            if not (base / SATA_META).exists():
                raise CollectionMismatchError(f"{base}: no {SATA_META} (not a `sata collect` dataset)")
            if out.exists() and any(out.iterdir()):
                raise CollectionMismatchError(f"{out} is not an empty folder and holds no collection")
            _copy_base(base, out)
        state = load_collection_metadata(out)
        if "dagger" not in state:
            raise CollectionMismatchError(f"{out} is a collection without DAgger rounds; give a new --out (it is "
                                          "created from --data)")  # fmt: skip
        _recover(out, state)
        verify_collection(out, state)

        task, task_config = state["task"], state["env"]["task_config"]
        if env_factory is None:
            from sata import envs

            cls = envs.task_class(task)
            env = cls(config=cls.config_class.from_json_dict(task_config))
        else:
            env = env_factory(task, task_config)
        try:
            u = env.unwrapped
            recorded_env = _jsonable(u.dataset_metadata())
            recorded_env.pop("sata_version", None)
            want_env = {k: v for k, v in state["env"].items() if k != "sata_version"}
            diffs = sorted(k for k in set(recorded_env) | set(want_env) if recorded_env.get(k) != want_env.get(k))
            if diffs:
                raise CollectionMismatchError(f"{out}: this version's {task!r} env differs from the recorded "
                                              f"one in {', '.join(diffs)}; label with the version that recorded "
                                              "it")  # fmt: skip
            camera_video = any(f.get("dtype") == "video" for f in state["features"].values())
            features = features_from_env(env, camera_video=camera_video)
            if _jsonable(features) != state["features"]:
                differ = sorted(set(features) ^ set(state["features"])) or "their shapes"
                raise CollectionMismatchError(f"{out}: the env's features differ from the recorded ones ({differ})")
            if policy is not None:
                from sata.eval.rollout import resolve_checkpoint

                ckpt = resolve_checkpoint(policy)
                key = {"policy": str(ckpt), "policy_sha256": sha256_file(ckpt / "model.safetensors")}
                learner = PolicyLearner(ckpt, str(u.task_description), inference)
            else:
                key = {"policy": str(getattr(learner, "name", type(learner).__name__)), "policy_sha256": None}
            key.update(beta=float(beta), inference=_jsonable(inference or {}), labeller="privileged")
            rounds = state["dagger"]["rounds"]
            last = rounds[-1] if rounds else None
            same = last is not None and all(last.get(k) == v for k, v in key.items())
            if same and last["episodes"] != episodes:
                raise CollectionMismatchError(f"{out}: round {last['round']} was asked for {last['episodes']} "
                                              f"episodes, not {episodes}; rerun with that number to "
                                              "resume")  # fmt: skip
            if not same:
                last = {"round": len(rounds) + 1, **key, "episodes": int(episodes)}
                rounds.append(last)
            actor = DaggerActor(make_labeller(env), learner, beta, last["round"])
            source = RoundSeeds(last, actor)
            done = source.recorded(state)
            bar = tqdm(total=episodes, initial=done, desc=f"dagger round {last['round']}", unit="ep",
                       disable=not progress)  # fmt: skip
            try:
                record_sessions(env, actor, state, out, features, 1, source, lambda n: bar.update(n))
            finally:
                bar.close()
        finally:
            env.close()
    return out


def round_summary(state: dict, round_index: int) -> dict:
    """The learner's outcomes in one round: episodes, successes, end events, mean label L1."""
    eps = [e for e in state["episodes"] if e.get("dagger_round") == round_index]
    events: dict[str, int] = {}
    for e in eps:
        events[str(e.get("end_event"))] = events.get(str(e.get("end_event")), 0) + 1
    return {
        "round": round_index,
        "episodes": len(eps),
        "learner_successes": sum(1 for e in eps if e.get("is_success")),
        "frames": sum(int(e["frames"]) for e in eps),
        "end_events": events,
        "mean_label_l1": float(np.mean([e["label_l1"] for e in eps])) if eps else None,
    }
