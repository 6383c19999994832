"""The planner of the paper's protocol ("Experimental Setup": 200 demonstrations per task, 20 epochs at batch 64,
Adam at 1e-4, 3 seeds; Tables I and II): presets, the typed configuration of a benchmark, and the list of its
independent runs ``(task, method, seed)`` with the datasets they need.

Nothing here collects, trains or evaluates: ``sata.experiments.steps`` holds one run's steps and
``sata.experiments.executors`` the engines that run them (one after another here, or as Ray tasks).

Presets (``PRESETS``): ``paper`` is the paper's recipe; ``cpu`` keeps its data and epochs and scales the policy
down to fit two CPU cores; ``demo`` is the 15-minute demonstration of ``sata demo``. Every preset states what it
scales down, and the tables repeat it.
"""

from __future__ import annotations

import dataclasses
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

MAIN_METHODS = ("vision_only", "tactile_flat", "tactile_global", "sata")
"""Table I's columns: the three baselines and SaTA."""
ABLATION_METHODS = ("sata", "sata_concat", "sata_raw_pose", "sata_world")
"""Table II's rows: SaTA, w/o FiLM, w/o Fourier, world frame."""
ABLATION_TASK = "card_slide"
"""The paper runs the ablation on card sliding; without that task, on every task."""
TRANSFER_METHODS = ("sata", "sata_world", "tactile_global")
EXPERIMENTS = ("main", "transfer")
FORMAT = "sata-benchmark-run/1"


@dataclass(frozen=True)
class Preset:
    """A named protocol. ``steps`` (when set) fixes the training steps instead of ``epochs``."""

    name: str
    size: str  # the policy's size preset (--policy.size)
    demos: int  # demonstrations per task
    epochs: float
    batch_size: int
    lr: float
    seeds: tuple[int, ...]
    eval_episodes: int
    device: str = "cpu"
    steps: int | None = None
    tasks: tuple[str, ...] | None = None  # None: every registered task
    methods: tuple[str, ...] | None = None  # None: Table I's methods everywhere, Table II's on the ablation task
    n_videos: int = 0  # videos of the first evaluation episodes of each run
    checkpoints: int = 4  # checkpoints per training (resume points); only the last is kept at the end
    keep_checkpoints: bool = False  # keep every checkpoint (the ladder evaluates them by rollouts)
    # Which scripted expert records the demonstrations: "privileged", "blind", "observed", or "auto" (the
    # observed expert where the task has one: its actions are a function of what the policy observes).
    expert: str = "privileged"
    # Record observation.environment_state (the privileged state) too, so that the ladder's rung 0 can train
    # on the same demonstrations; the paper's methods ignore it.
    privileged_state: bool = False
    # Record this long after each demonstration's success (TaskConfig.hold_after_success_s): the demonstrations
    # then show what follows reaching the goal (lifting off and staying off), not an episode cut at success.
    hold_after_success_s: float = 0.0
    # How the trained policies run in evaluation (sata.eval.rollout.inference_settings); empty: as trained.
    inference: dict = field(default_factory=dict)
    # The checkpoint a run reports: 0 -> the last one, fixed in advance; N > 0 -> chosen by rollouts
    # (sata.eval.select): each of the last ``select_last`` saved checkpoints runs N episodes on validation
    # seeds, the best (success, then progress, then the later step) runs the evaluation episodes on evaluation
    # seeds. The candidates are kept until the choice is made; then only the chosen and the last.
    select_episodes: int = 0
    select_last: int = 4
    scaled_down: str = ""  # what differs from the paper's recipe, said in the output and in the tables
    # Task config overrides of one task's collection and evaluation ({task: {field: value}};
    # ``BenchmarkConfig.env_overrides`` go over them): the demo's usb_mate with both arms' bases and the port at
    # their nominal poses.
    env_overrides: dict = field(default_factory=dict)
    # Extra ``--policy.KEY=VALUE`` of lerobot-train for one method ({method: {key: value}}; the benchmark's
    # ``policy_overrides`` go over them): the demo's ``sata`` without cameras.
    method_policy_overrides: dict = field(default_factory=dict)
    collect_workers: int = 1  # processes that record a dataset (sata.data.collect_parallel), merged at the end
    # Priors of the time estimates (sata.experiments.progress.Estimator) where the preset's runs differ from the
    # cpu size's (None: the Estimator's own): a training step at batch 64 (s), a recorded demonstration (s).
    step_s_prior: float | None = None
    demo_s_prior: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


# The demo's usb_mate: both arms' bases and the port at their nominal poses, so that what varies between episodes
# is the plug's pose in the right hand (the "plug-only" variant of docs/results.md sessions 17-20).
DEMO_USB_MATE_ENV = {"base_offset_m": [0.0, 0.0, 0.0], "base_yaw_rad": 0.0, "port_offset_x_m": 0.0,
                     "port_offset_y_m": 0.0, "port_yaw_rad": 0.0}  # fmt: skip
DEMO_STEPS = 3000

PRESETS: dict[str, Preset] = {
    # The paper's three tasks (its USB-C row is the bimanual usb_mate). Its checkpoint: chosen by rollouts on
    # validation seeds among the last four of eight (the second half of training), as in the cpu preset.
    "paper": Preset("paper", "paper", demos=200, epochs=20, batch_size=64, lr=1e-4, seeds=(0, 1, 2),
                    eval_episodes=20, device="cuda", tasks=("usb_mate", "bulb_install", "card_slide"),
                    checkpoints=8, select_episodes=20, select_last=4),
    # The recipe docs/results.md measured on card_slide: the observed expert, 0.5 s recorded past each success,
    # 200 demonstrations, the paper's 20 epochs (rung 0 rose from 35 % at 3,000 steps, 5 epochs, to 80 % at
    # 12,000, 20 epochs), the cpu-size policy (chunks predicted as offsets from the state), 20 evaluation
    # episodes with temporal ensembling. The checkpoint: chosen by 20 validation episodes of each of the last
    # four of eight checkpoints (usb_mate plug-only, three seeds: sata 74 % at the fixed last step, 85 % chosen;
    # vision_only 25 % and 53 %; success swings between checkpoints 1,500 steps apart).
    # Its tasks: the learning issue's three (the one-handed usb_insert in place of usb_mate).
    # The optimizer: the cpu size's (Adam at 1e-3, a cosine to 1e-5 after 500 warm-up steps; session 24: the
    # paper's constant 1e-4 underfits at this budget); the runs of sessions 8-23 used the constant 1e-4.
    "cpu": Preset("cpu", "cpu", demos=200, epochs=20, batch_size=64, lr=1e-3, seeds=(0, 1, 2), eval_episodes=20,
                  tasks=("card_slide", "usb_insert", "bulb_install"), expert="auto",
                  privileged_state=True, hold_after_success_s=0.5, checkpoints=8, select_episodes=20, select_last=4,
                  inference={"n_action_steps": 1, "temporal_ensemble_coeff": 0.01},
                  scaled_down="the cpu-size policy (narrow CNNs on 64x64 cameras and 16x16 pads, width 128, 2+2 "
                  "layers, no dropout, chunks of 20 predicted as offsets from the joint state), Adam at 1e-3 "
                  "decayed by a cosine, temporal ensembling (0.01) in evaluation"),
    # `sata demo`: a policy that learns in 15 minutes on two CPU cores (docs/experiments.md, "sata demo"). The
    # task: usb_mate with both arms' bases and the port at their nominal poses, so that what varies is the
    # plug's pose in the right hand, which touch tells (docs/results.md sessions 17-20: sata 85 %, vision_only
    # 53 % at 12,000 steps on 200 demonstrations). The policy: sata at the cpu size without cameras (its pads'
    # tokens, their anchors and the joint state: without the three cameras' CNNs and tokens a step at batch 32
    # takes 0.12 s of update on an idle core, and the approach they would show is fixed here), trained on the
    # observed expert's demonstrations: 85 % and 75 % on two training seeds, 0 % at 1,500 steps (session 27).
    "demo": Preset("demo", "cpu", demos=60, epochs=0, batch_size=32, lr=1e-3, seeds=(0,), eval_episodes=20,
                   steps=DEMO_STEPS, tasks=("usb_mate",), methods=("sata",), n_videos=1, checkpoints=1,
                   expert="observed", hold_after_success_s=0.5,
                   inference={"n_action_steps": 1, "temporal_ensemble_coeff": 0.01},
                   env_overrides={"usb_mate": DEMO_USB_MATE_ENV},
                   method_policy_overrides={"sata": {"use_cameras": False}}, collect_workers=2,
                   step_s_prior=0.27, demo_s_prior=3.6,  # session 27, idle machine: 0.135 s a step at batch 32
                   scaled_down=f"usb_mate with the bases and the port at their nominal poses (only the plug's pose in "
                   f"the hand varies), sata only, without cameras, 60 demonstrations of the observed expert, "
                   f"{DEMO_STEPS} training steps at batch 32, one seed, 20 evaluation episodes with temporal "
                   "ensembling (0.01), the cpu-size policy"),
    # The pipeline end to end in a few minutes, not a measurement (the demo until session 27: usb_insert, sata
    # and vision_only, 16 demonstrations, 200 steps; both fail every episode). The executors' tests use it.
    "smoke": Preset("smoke", "cpu", demos=16, epochs=0, batch_size=32, lr=1e-3, seeds=(0,), eval_episodes=5,
                    steps=200, tasks=("usb_insert",), methods=("sata", "vision_only"), n_videos=1, checkpoints=1,
                    scaled_down="usb_insert only, sata and vision_only, 16 demonstrations, 200 training steps at "
                    "batch 32 (about 6 epochs), one seed, 5 evaluation episodes, the cpu-size policy: the pipeline "
                    "end to end, not a measurement"),
}  # fmt: skip


@dataclass(frozen=True)
class RunSpec:
    task: str
    method: str
    seed: int
    experiment: str = "main"

    @property
    def key(self) -> str:
        return f"{self.task}/{self.method}/seed{self.seed}"


def known_tasks() -> tuple[str, ...]:
    from sata.envs import TASKS

    return tuple(TASKS)


def check_names(tasks: Sequence[str] | None, methods: Sequence[str] | None) -> None:
    """A ValueError listing the known names for an unknown task or method."""
    from sata.policies.sata import METHODS

    for t in tasks or ():
        if t not in known_tasks():
            raise ValueError(f"unknown task {t!r}; known tasks: {', '.join(known_tasks())}")
    for m in methods or ():
        if m not in METHODS:
            raise ValueError(f"unknown method {m!r}; known methods: {', '.join(METHODS)}")


def plan(
    preset: Preset,
    tasks: Sequence[str] | None = None,
    methods: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    experiment: str = "main",
) -> list[RunSpec]:
    """The runs of a benchmark, in order (task, method, seed). Without ``methods``: Table I's methods on every
    task and Table II's ablations on ``card_slide`` (on every task if it is not registered); the transfer
    experiment's methods for ``experiment="transfer"``."""
    if experiment not in EXPERIMENTS:
        raise ValueError(f"unknown experiment {experiment!r}; known: {', '.join(EXPERIMENTS)}")
    tasks = list(tasks or preset.tasks or known_tasks())
    methods = methods or preset.methods
    check_names(tasks, methods)
    seeds = list(preset.seeds if seeds is None else seeds)
    runs = []
    for task in tasks:
        if methods:
            ms = list(methods)
        elif experiment == "transfer":
            ms = list(TRANSFER_METHODS)
        else:
            ablate = task == ABLATION_TASK or ABLATION_TASK not in known_tasks()
            ms = list(MAIN_METHODS) + [m for m in ABLATION_METHODS if ablate and m not in MAIN_METHODS]
        runs.extend(RunSpec(task, m, s, experiment) for m in ms for s in seeds)
    return runs


def select(runs: list[RunSpec], only: Sequence[str] | None = None, shard: str | None = None) -> list[RunSpec]:
    """``only``: keys ``task/method/seed<k>`` (a ``*`` matches anything in a part); ``shard``: ``i/n``, every
    n-th run from the i-th (0-based)."""
    if only:
        pats = [re.compile("^" + re.escape(o).replace(r"\*", "[^/]*") + "$") for o in only]
        runs = [r for r in runs if any(p.match(r.key) for p in pats)]
    if shard:
        m = re.fullmatch(r"(\d+)/(\d+)", shard)
        if not m or int(m[1]) >= int(m[2]):
            raise ValueError(f"--shard wants i/n with 0 <= i < n, got {shard!r}")
        i, n = int(m[1]), int(m[2])
        runs = runs[i::n]
    return runs


# ------------------------------------------------------------------------------------------------
# folders, regions and the dataset


def run_dir(out: str | Path, spec: RunSpec) -> Path:
    top = "runs" if spec.experiment == "main" else spec.experiment
    return Path(out) / top / spec.task / spec.method / f"seed{spec.seed}"


def transfer_regions(task: str, shift_m: float) -> tuple[dict, dict]:
    """(source, target) env overrides of the transfer experiment: the task moved by -shift_m (training) and
    +shift_m (evaluation) along y of the arm's base frame, so that the poses of the pads in the arm's root frame
    (``sata_world``) and the arm's joint state differ between the regions while those in the hand frame do not.

    On the tasks that start from a grasp (``SataEnv.starts_from_grasp``: bulb_install, usb_insert, usb_mate) the
    arm's start posture moves (``arm_start_m``, with the base's per-episode half-widths as its own), since their
    socket or port is placed from the grasp and a moved base carries the whole scene along (session 34: no
    observation changes). On card_slide the arm's nominal base moves (``base_pos_m``) and the deck stays on the
    table. With the +-5 cm per-episode offset, a shift of 8 cm leaves the two regions 6 cm apart."""
    from sata.envs import task_class

    cls = task_class(task)
    config = cls.config_class()
    if cls.starts_from_grasp:
        x, y, z = config.arm_start_m
        half = [float(h) for h in config.base_offset_m]
        return tuple({"arm_start_m": [x, round(y + sign * shift_m, 6), z], "arm_start_offset_m": half}
                     for sign in (-1, 1))  # fmt: skip
    x, y, z = config.base_pos_m
    return ({"base_pos_m": [x, round(y - shift_m, 6), z]}, {"base_pos_m": [x, round(y + shift_m, 6), z]})


def expert_for(preset: Preset, task: str) -> str:
    """The expert kind that records ``task``'s demonstrations under ``preset``."""
    if preset.expert != "auto":
        return preset.expert
    from sata.envs import task_class

    return "observed" if "observed" in task_class(task).expert_kinds else "privileged"


def dataset_dir(out: str | Path, task: str, collect_overrides: dict | None = None, expert: str = "privileged",
                privileged_state: bool = False, hold_after_success_s: float = 0.0) -> Path:  # fmt: skip
    """``<out>/data/<task>``, tagged with the expert (when not the privileged one), the privileged state, the
    hold after success and the env overrides, so that differently recorded demonstrations never share a
    folder."""
    tags = [f"expert={expert}"] if expert != "privileged" else []
    tags += ["state"] if privileged_state else []
    tags += [f"hold={hold_after_success_s:g}s"] if hold_after_success_s else []
    if tags:
        task = f"{task}+{'+'.join(tags)}"
    if not collect_overrides:
        return Path(out) / "data" / task
    tag = "_".join(f"{k}={'x'.join(f'{v:g}' for v in v) if isinstance(v, list | tuple) else v}"
                   for k, v in sorted(collect_overrides.items()))  # fmt: skip
    return Path(out) / "data" / f"{task}@{tag}"




# ------------------------------------------------------------------------------------------------
# the configuration of a benchmark

STEP_NAMES = ("collect", "train", "evaluate")
"""The steps of a run that an executor schedules, each with its own resources."""
RESOURCE_NAMES = ("num_cpus", "num_gpus")


def preset_named(preset: str | Preset) -> Preset:
    """``PRESETS[name]``, or a ValueError listing the known presets."""
    if isinstance(preset, Preset):
        return preset
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known presets: {', '.join(PRESETS)}")
    return PRESETS[preset]


@dataclass(frozen=True)
class BenchmarkConfig:
    """One benchmark, resolved: every recipe field left ``None`` takes the preset's value at construction, so
    that the executors and the steps read one object instead of a list of keywords."""

    out: Path  # the benchmark folder: data/, runs/, transfer/, tables/ (with Ray: on a filesystem every node sees)
    preset: Preset
    tasks: tuple[str, ...] | None = None  # None: the preset's, else every registered task
    methods: tuple[str, ...] | None = None  # None: the preset's, else Table I's (and Table II's on card_slide)
    seeds: tuple[int, ...] | None = None  # None: the preset's
    demos: int | None = None  # demonstrations per task
    epochs: float | None = None  # steps = ceil(epochs * frames / batch_size), unless ``steps`` is set
    steps: int | None = None
    batch_size: int | None = None  # the effective batch: over all ``train_processes`` together
    lr: float | None = None
    eval_episodes: int | None = None
    device: str | None = None  # training and evaluation device
    experiment: str = "main"  # "main" (Tables I and II) or "transfer"
    # transfer: the task moves by -shift in y of the arm's base frame for training, +shift for evaluation (the arm's
    # start posture on the grasp tasks, its base on card_slide: transfer_regions)
    transfer_shift_m: float = 0.08
    # Task config overrides of every run's collection and evaluation (e.g. card_slide's fan_offset_deg=0, its
    # target fixed); its datasets get a folder of their own (``dataset_dir`` tags them).
    env_overrides: dict | None = None
    eval_env_overrides: dict | None = None  # task config overrides at evaluation only (over env_overrides)
    policy_overrides: dict | None = None  # extra --policy.KEY=VALUE of lerobot-train
    n_videos: int | None = None  # videos of the first evaluation episodes of each run
    checkpoints: int | None = None  # checkpoints per training (resume points); None: the preset's
    select_episodes: int | None = None  # validation episodes per candidate checkpoint (0: the last); None: preset's
    eval_workers: int = 1  # evaluation processes of one run
    train_threads: int | None = 1  # OMP_NUM_THREADS of each training process; None: torch's default
    train_processes: int = 1  # data-parallel training processes of one run (accelerate launch --num_processes)
    only: tuple[str, ...] | None = None  # keys task/method/seed<k> (* matches a part)
    shard: str | None = None  # "i/n": every n-th run from the i-th
    overwrite: bool = False  # redo runs whose training configuration changed
    reevaluate: bool = False  # evaluate finished runs again, reusing their checkpoints
    collect_only: bool = False
    build_tables: bool = True
    # Per-step resources an executor reserves (Ray's num_cpus / num_gpus), over the defaults of ``resources``:
    # {"train": {"num_gpus": 0.5}}.
    resource_overrides: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        p = preset_named(self.preset)
        if self.checkpoints is not None and self.checkpoints != p.checkpoints:
            if self.checkpoints < 1:
                raise ValueError(f"checkpoints must be at least 1, got {self.checkpoints}")
            p = dataclasses.replace(p, checkpoints=self.checkpoints)
        if self.select_episodes is not None and self.select_episodes != p.select_episodes:
            if self.select_episodes < 0:
                raise ValueError(f"select_episodes must be 0 (the last checkpoint) or more, got {self.select_episodes}")
            p = dataclasses.replace(p, select_episodes=self.select_episodes)
        resolved: dict[str, Any] = {"out": Path(self.out), "preset": p, "checkpoints": p.checkpoints,
                                    "select_episodes": p.select_episodes}
        if self.steps is None and self.epochs is None:
            resolved["steps"], resolved["epochs"] = p.steps, p.epochs
        for name in ("demos", "batch_size", "lr", "eval_episodes", "device", "n_videos"):
            if getattr(self, name) is None:
                resolved[name] = getattr(p, name)
        for name in ("tasks", "methods", "seeds", "only"):
            if getattr(self, name) is not None:
                resolved[name] = tuple(getattr(self, name))
        for name, value in resolved.items():
            object.__setattr__(self, name, value)
        if self.experiment not in EXPERIMENTS:
            raise ValueError(f"unknown experiment {self.experiment!r}; known: {', '.join(EXPERIMENTS)}")
        for name in ("eval_workers", "train_processes", "batch_size", "demos"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be at least 1, got {getattr(self, name)}")
        if self.batch_size % self.train_processes:
            raise ValueError(f"batch size {self.batch_size} is the effective batch over {self.train_processes} "
                             f"training processes and must divide by it (each process takes batch_size / "
                             f"train_processes)")  # fmt: skip
        for step, res in self.resource_overrides.items():
            if step not in STEP_NAMES:
                raise ValueError(f"unknown step {step!r} in resources; known steps: {', '.join(STEP_NAMES)}")
            for name, value in res.items():
                if name not in RESOURCE_NAMES:
                    raise ValueError(f"unknown resource {step}.{name}; known: {', '.join(RESOURCE_NAMES)}")
                if not isinstance(value, int | float) or value < 0:
                    raise ValueError(f"resource {step}.{name} must be a number >= 0, got {value!r}")

    @property
    def rollouts_per_run(self) -> int:
        """Episodes each run rolls out in its target region: the evaluation's and the checkpoint choice's."""
        return self.eval_episodes + self.select_episodes * self.preset.select_last

    @property
    def recipe(self) -> str:
        return f"{self.epochs:g} epochs" if self.steps is None else f"{self.steps} steps"

    def changed_from_preset(self) -> dict[str, Any]:
        """The recipe fields that differ from the preset's."""
        p = self.preset
        pairs = (("demos", self.demos, p.demos), ("epochs", self.epochs if self.steps is None else p.epochs, p.epochs),
                 ("steps", self.steps, p.steps), ("batch_size", self.batch_size, p.batch_size), ("lr", self.lr, p.lr),
                 ("eval_episodes", self.eval_episodes, p.eval_episodes), ("device", self.device, p.device))  # fmt: skip
        return {k: v for k, v, d in pairs if v != d}

    @property
    def resources(self) -> dict[str, dict[str, float]]:
        """What each step of a run occupies: collection the preset's ``collect_workers`` CPUs; training
        ``train_processes`` processes of ``train_threads`` threads, with a GPU each on a CUDA device; evaluation
        ``eval_workers`` CPUs and, on a CUDA device, a GPU. ``resource_overrides`` replaces any of them."""
        gpu = str(self.device).startswith("cuda")
        n = self.train_processes
        res = {
            "collect": {"num_cpus": self.preset.collect_workers, "num_gpus": 0},
            "train": {"num_cpus": n * (self.train_threads or 1), "num_gpus": n if gpu else 0},
            "evaluate": {"num_cpus": self.eval_workers, "num_gpus": 1 if gpu else 0},
        }
        for step, over in self.resource_overrides.items():
            res[step] = {**res[step], **over}
        return res

    def runs(self) -> list[RunSpec]:
        """The selected runs, in plan order."""
        return select(plan(self.preset, self.tasks, self.methods, self.seeds, self.experiment), self.only, self.shard)


@dataclass(frozen=True)
class DatasetJob:
    """One dataset to collect (or reuse): a task's demonstrations, recorded in one region."""

    task: str
    region: dict | None  # env overrides of the region the demonstrations are recorded in (transfer: the source)
    expert: str
    collect_overrides: dict | None  # everything passed to the collector's task config
    root: Path

    @property
    def key(self) -> tuple[str, str]:
        return dataset_key(self.task, self.region)


def dataset_key(task: str, region: dict | None) -> tuple[str, str]:
    return task, json.dumps(region, sort_keys=True)


@dataclass(frozen=True)
class RunEnvs:
    """Where a run's demonstrations come from and where it is evaluated."""

    source: dict | None  # the collection region (None: the task's default)
    target: dict  # evaluation overrides, written to eval.json
    source_eval: dict | None  # transfer only: evaluation back in the source region, written to eval_source.json


def run_envs(cfg: BenchmarkConfig, spec: RunSpec) -> RunEnvs:
    env = {**cfg.preset.env_overrides.get(spec.task, {}), **(cfg.env_overrides or {})}
    if spec.experiment == "transfer":
        source, target = transfer_regions(spec.task, cfg.transfer_shift_m)
        base = {**env, **(cfg.eval_env_overrides or {})}
        return RunEnvs({**env, **source}, {**base, **target}, {**base, **source})
    return RunEnvs(env or None, {**env, **(cfg.eval_env_overrides or {})}, None)


def dataset_jobs(cfg: BenchmarkConfig, runs: Sequence[RunSpec]) -> list[DatasetJob]:
    """The datasets ``runs`` need, once each, in the order they are first needed."""
    p = cfg.preset
    jobs: dict[tuple, DatasetJob] = {}
    for spec in runs:
        region = run_envs(cfg, spec).source
        if dataset_key(spec.task, region) in jobs:
            continue
        collect_overrides = {**(region or {}), **({"privileged_state": True} if p.privileged_state else {})}
        if p.hold_after_success_s:
            collect_overrides["hold_after_success_s"] = p.hold_after_success_s
        expert = expert_for(p, spec.task)
        root = dataset_dir(cfg.out, spec.task, region, expert, p.privileged_state, p.hold_after_success_s)
        jobs[dataset_key(spec.task, region)] = DatasetJob(spec.task, region, expert, collect_overrides or None, root)
    return list(jobs.values())
