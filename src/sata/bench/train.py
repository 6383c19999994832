"""``sata bench train``: end-to-end training throughput through ``lerobot-train`` (data loading included), for
the ``cpu``-preset methods, today's configuration (``baseline``) and stock LeRobot ACT at equal size, in one run.

Every row is a real ``lerobot-train`` process on a recorded dataset (``--log_freq=1``, no checkpoints). What is
timed: LeRobot's own per-step fields in its log, ``updt_s`` (forward, backward, optimizer step, measured by
``update_policy``) plus ``data_s`` (waiting for the next batch from the DataLoader, the uint8-to-float
conversion and the preprocessor: normalisation), i.e. the whole loop body of a step. Startup (imports,
dataset and cache, policy creation, spawning the DataLoader's workers) and the first ``warmup`` steps are
excluded. ``ms_per_step`` is the mean of ``updt_s + data_s`` over the timed steps (its median beside it), and
``samples_per_s`` is ``batch_size`` over that mean: the throughput a user gets. With ``rounds > 1`` every row is
run that many times, round-robin (the order reversed every other round), and its timed steps are pooled: on a
shared machine the load changes over minutes, and this spreads the change over all rows.

Rows:

- ``baseline``: ``sata`` as it trained before this benchmark existed: float32, eager, the camera feature map
  unpooled (``camera_pool=0``), torch's dropout (``cpu_fast_dropout=false``), glibc's default malloc
  (``cpu_malloc_tuning=false``, ``SATA_MALLOC_TUNING=0``), the loop Adam (``optimizer_fused=false``), LeRobot's
  per-sample PNG decoding (``SATA_FRAME_CACHE=0``) with only the action-chunk fix of
  ``sata.experiments.train_entry``, ``--num_workers=0`` (the protocol's old setting). The exact rewrites that
  have no switch (cached sine positions, the cVAE's CLS-only last layer, cameras as one batch, the random
  shift as one gather, the finiteness check's fast path) run in this row too, so its ratio understates them.
- one row per method (``sata``, ``tactile_flat``, ...): ``lerobot-train --policy.type=sata`` at the ``cpu``
  preset's current defaults, with the data path a user gets (the frame cache of ``sata.data.cache``) and
  ``--num_workers`` workers.
- ``vision_only[resnet18]`` and ``lerobot_act[resnet18]``: our ``vision_only`` with ACT's ResNet18 backbone and
  LeRobot's ACT (``--policy.type=act --policy.pretrained_backbone_weights=null``) at the same width, layers,
  chunk and cameras (ACT is given only the two cameras as inputs, ``--policy.input_features``), same data path
  and workers. Ours trains under bf16 autocast where the CPU has native bf16 (``cpu_dtype=auto``); stock ACT
  trains in float32 by default, so ``lerobot_act[resnet18,bf16]`` is ACT with LeRobot's own mixed precision
  (``--policy.use_amp=true``: Accelerate's bf16 autocast on the CPU), for the comparison at equal precision.

Inference (``infer_ms``): ``predict_action_chunk`` on one observation of the dataset's shapes, in this process,
median of 50 calls; ``ensemble_ms``: ``select_action`` with temporal ensembling (coefficient 0.01, a query
every control step), the cost an evaluation step adds to the simulator's.
"""

from __future__ import annotations

import json
import os
import re
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import torch

from sata.bench.timing import environment, time_ms
from sata.policies.sata.configuration_sata import SIZES

# The cpu preset, stated for LeRobot's ACT (its widths, depths and dropout, read from SIZES["cpu"]; ACT has only
# ResNet backbones).
ACT_EQUAL_SIZE = {k: SIZES["cpu"][k] for k in ("dim_model", "n_heads", "dim_feedforward", "n_encoder_layers",
                                               "n_decoder_layers", "n_vae_encoder_layers", "chunk_size",
                                               "n_action_steps", "dropout")}  # fmt: skip
# Today's configuration (before this benchmark): the fields whose cpu-preset defaults may change, and the
# data path.
BASELINE_POLICY = {"camera_pool": 0, "cpu_dtype": "float32", "channels_last": False, "cpu_fast_dropout": False,
                   "cpu_malloc_tuning": False, "optimizer_fused": False}  # fmt: skip
BASELINE_ENV = {"SATA_FRAME_CACHE": "0", "SATA_MALLOC_TUNING": "0"}
DEFAULT_METHODS = ("sata", "tactile_flat", "vision_only")

_STEP = re.compile(r"\bstep:\S+ smpl:\S+ .*?\bupdt_s:([\d.]+) data_s:([\d.]+)")


def default_dataset(episodes: int = 20, cache_dir: str | Path | None = None) -> Path:
    """A small card_slide dataset recorded with ``sata.data.collect.collect`` into a cache folder (reused)."""
    from sata.data.collect import collect

    base = Path(cache_dir or os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "sata" / "bench_train"
    return collect("card_slide", episodes, base / f"card_slide_{episodes}", progress=False, commit_every=10)


def _lerobot_train() -> list[str]:
    """Plain ``lerobot-train`` (the console script beside this Python, else its module)."""
    script = Path(sys.executable).parent / "lerobot-train"
    return [str(script)] if script.is_file() else [sys.executable, "-m", "lerobot.scripts.lerobot_train"]


def parse_steps(log_text: str) -> list[tuple[float, float]]:
    """(updt_s, data_s) of every step line in a ``lerobot-train`` log written with ``--log_freq=1``."""
    return [(float(m[1]), float(m[2])) for m in _STEP.finditer(log_text)]


def _camera_features(root: Path) -> tuple[dict, dict, str]:
    """(input features, output features, JSON of ACT's input features: state and cameras, no tactile)."""
    from lerobot.configs.types import FeatureType
    from lerobot.datasets import LeRobotDatasetMetadata
    from lerobot.utils.feature_utils import dataset_to_policy_features

    meta = LeRobotDatasetMetadata("local/bench", root=root)
    feats = dataset_to_policy_features(meta.features)
    outputs = {k: v for k, v in feats.items() if v.type is FeatureType.ACTION}
    inputs = {k: v for k, v in feats.items() if k not in outputs}
    act = {k: {"type": v.type.name, "shape": list(v.shape)} for k, v in inputs.items()
           if v.type is FeatureType.STATE or (v.type is FeatureType.VISUAL and "tactile_" not in k)}  # fmt: skip
    return inputs, outputs, json.dumps(act)


def parse_row(spec: str) -> tuple[str, dict[str, str]]:
    """A method row as given to ``--methods``: ``sata`` or ``sata[cpu_dtype=bfloat16_training,camera_pool=2]``
    (the method at the cpu preset with SataConfig fields set, as ``--policy.<field>=<value>``). Returns the method
    and the fields; an unknown method or field is an error that lists the known ones."""
    import dataclasses

    from sata.policies.sata import METHODS, SataConfig

    m = re.fullmatch(r"([A-Za-z0-9_]+)(?:\[([^\]]*)\])?", spec)
    if not m:
        raise ValueError(f"bad row {spec!r}: expected METHOD or METHOD[field=value,...]")
    method, body = m[1], m[2]
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r} in row {spec!r}; known: {', '.join(METHODS)}")
    fields = {f.name for f in dataclasses.fields(SataConfig)}
    overrides: dict[str, str] = {}
    for part in filter(None, (body or "").split(",")):
        key, eq, value = part.partition("=")
        key = key.strip()
        if not eq or not key or not value.strip():
            raise ValueError(f"bad override {part!r} in row {spec!r}: expected field=value")
        if key not in fields:
            raise ValueError(f"unknown SataConfig field {key!r} in row {spec!r}; known: {', '.join(sorted(fields))}")
        overrides[key] = value.strip()
    return method, overrides


def _cli(value) -> str:
    """A config value as draccus reads it on the command line (booleans in lower case)."""
    return str(value).lower() if isinstance(value, bool) else str(value)


def _row_command(kind: str, method: str, common: list[str], act_inputs: str, workers: int) -> tuple[list[str], dict]:
    # kind: "baseline", "method", "resnet18" (our vision_only with ResNet18), "act" or "act_bf16" (stock ACT)
    """The lerobot-train command line and extra environment of one row."""
    if kind == "baseline":
        from sata.experiments.protocol import lerobot_train_executable

        cmd = [*lerobot_train_executable(), "--policy.type=sata", "--policy.method=sata", "--policy.size=cpu",
               *[f"--policy.{k}={_cli(v)}" for k, v in BASELINE_POLICY.items()], "--num_workers=0"]  # fmt: skip
        return cmd + common, dict(BASELINE_ENV)
    if kind in ("act", "act_bf16"):
        amp = ["--policy.use_amp=true"] if kind == "act_bf16" else []
        cmd = [*_lerobot_train(), "--policy.type=act", "--policy.pretrained_backbone_weights=null", *amp,
               *[f"--policy.{k}={v}" for k, v in ACT_EQUAL_SIZE.items()],
               f"--policy.input_features={act_inputs}"]  # fmt: skip
    else:
        method, overrides = parse_row(method)
        cmd = [*_lerobot_train(), "--policy.type=sata", f"--policy.method={method}", "--policy.size=cpu",
               *[f"--policy.{k}={v}" for k, v in overrides.items()]]  # fmt: skip
        if kind == "resnet18":
            cmd.append("--policy.backbone=resnet18")
    return cmd + common + [f"--num_workers={workers}"], {}


def _train_row(name, cmd, extra_env, out: Path, threads: int, warmup: int) -> tuple[list[tuple[float, float]], float]:
    """Runs one lerobot-train process; returns the (updt_s, data_s) of its steps after the warm-up, and its wall
    time."""
    env = dict(os.environ)
    src = str(Path(__file__).resolve().parents[2])  # this checkout's src/, for the subprocess and its workers
    env["PYTHONPATH"] = os.pathsep.join([src, *filter(None, [env.get("PYTHONPATH")])])
    env.update({"HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
                "TOKENIZERS_PARALLELISM": "false", **extra_env})  # fmt: skip
    log_path = out / f"{name}.log"
    t0 = time.perf_counter()
    with open(log_path, "w") as log:
        proc = subprocess.run([*cmd, f"--output_dir={out / name}"], stdout=log, stderr=subprocess.STDOUT, env=env)
    wall = time.perf_counter() - t0
    text = log_path.read_text(errors="replace")
    if proc.returncode != 0:
        raise RuntimeError(f"{name}: lerobot-train exited with {proc.returncode}; see {log_path}:\n{text[-3000:]}")
    steps = parse_steps(text)
    timed = steps[warmup:]
    if not timed:
        raise RuntimeError(f"{name}: {len(steps)} step lines in {log_path}, none after {warmup} warm-up steps")
    return timed, wall


def _typed(config_cls, field: str, value: str):
    """A ``field=value`` override's text as the SataConfig field's type (bool, int, float, str or None)."""
    import dataclasses

    default = next(f for f in dataclasses.fields(config_cls) if f.name == field).default
    if value in ("null", "None"):
        return None
    if isinstance(default, str):
        return value
    if isinstance(default, bool):
        return value.lower() in ("1", "true", "yes")
    for kind in (int, float):
        if isinstance(default, kind):
            return kind(value)
    try:
        return int(value)
    except ValueError:
        try:
            return float(value)
        except ValueError:
            return value


def _summary(timed: list[tuple[float, float]], batch_size: int) -> dict:
    total = [u + d for u, d in timed]
    mean = statistics.fmean(total)
    return {
        "samples_per_s": batch_size / mean if mean > 0 else float("inf"),
        "ms_per_step": mean * 1e3,
        "ms_per_step_median": statistics.median(total) * 1e3,
        "update_ms": statistics.fmean(u for u, _ in timed) * 1e3,
        "data_ms": statistics.fmean(d for _, d in timed) * 1e3,
        "timed_steps": len(timed),
    }


def _inference(name: str, inputs: dict, outputs: dict, threads: int) -> dict:
    """``infer_ms`` and ``ensemble_ms`` of a row's policy (fresh weights; the timing does not depend on them)."""
    from lerobot.configs.types import FeatureType

    from sata.policies.sata import SataConfig, SataPolicy

    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        g = torch.Generator().manual_seed(0)
        obs = {k: torch.rand(1, *ft.shape, generator=g) * (0.3 if ft.type is FeatureType.STATE else 1.0)
               for k, ft in inputs.items() if ft.type in (FeatureType.STATE, FeatureType.VISUAL)}  # fmt: skip
        res = {}
        for key, coeff in (("infer_ms", None), ("ensemble_ms", 0.01)):
            torch.manual_seed(0)
            extra = {} if coeff is None else {"temporal_ensemble_coeff": coeff, "n_action_steps": 1}
            if name.startswith("lerobot_act"):  # inference in float32 for both ACT rows (as sata's "auto")
                from lerobot.policies.act.configuration_act import ACTConfig
                from lerobot.policies.act.modeling_act import ACTPolicy

                cams = {k: v for k, v in inputs.items() if "tactile_" not in k}
                cfg = ACTConfig(input_features=cams, output_features=outputs, device="cpu",
                                pretrained_backbone_weights=None, **{**ACT_EQUAL_SIZE, **extra})  # fmt: skip
                policy = ACTPolicy(cfg)
            else:
                if name == "baseline":
                    method, over = "sata", dict(BASELINE_POLICY)
                elif name.endswith("[resnet18]"):
                    method, over = name.removesuffix("[resnet18]"), {"backbone": "resnet18"}
                else:
                    method, over = parse_row(name)  # draccus parses the command line; here the values are typed
                    over = {k: _typed(SataConfig, k, v) for k, v in over.items()}
                cfg = SataConfig(method=method, size="cpu", input_features=dict(inputs), output_features=dict(outputs),
                                 device="cpu", **over, **extra)  # fmt: skip
                policy = SataPolicy(cfg)
            policy.eval()
            if coeff is not None:
                policy.reset()
            fn = policy.predict_action_chunk if coeff is None else policy.select_action
            res[key] = time_ms(lambda fn=fn: fn(obs), warmup=5, min_repeats=50, max_repeats=50, budget_s=0)["ms_median"]
        return res
    finally:
        torch.set_num_threads(previous)


def run(
    dataset: str | Path | None = None,
    methods: Sequence[str] = DEFAULT_METHODS,
    steps: int = 40,
    warmup: int = 10,
    batch_size: int = 64,
    threads: int = 1,
    num_workers: int = 1,
    baseline: bool = True,
    compare_act: bool = True,
    out_dir: str | Path | None = None,
    episodes: int = 20,
    rounds: int = 1,
    print_fn=print,
) -> dict:
    """Trains every row for ``steps`` steps through lerobot-train and returns the result (``rows``, ``ratios``)."""
    import tempfile

    for m in methods:
        parse_row(m)  # an unknown method or field: an error listing the known ones
    if steps <= warmup:
        raise ValueError(f"steps ({steps}) must exceed the warm-up steps ({warmup})")
    load_start = _loadavg()
    root = Path(dataset) if dataset else default_dataset(episodes)
    inputs, outputs, act_inputs = _camera_features(root)
    out = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="sata-bench-train-"))
    out.mkdir(parents=True, exist_ok=True)
    common = ["--policy.device=cpu", "--policy.push_to_hub=false", f"--dataset.repo_id=local/{root.name}",
              f"--dataset.root={root.resolve()}", "--seed=0", f"--steps={steps}", f"--batch_size={batch_size}",
              "--wandb.enable=false", "--log_freq=1", "--save_checkpoint=false"]  # fmt: skip
    plan = ([("baseline", "baseline", "sata")] if baseline else []) + [(m, "method", m) for m in methods]
    if compare_act:
        plan += [("vision_only[resnet18]", "resnet18", "vision_only"), ("lerobot_act[resnet18]", "act", ""),
                 ("lerobot_act[resnet18,bf16]", "act_bf16", "")]  # fmt: skip
    timed: dict[str, list] = {name: [] for name, _, _ in plan}
    walls: dict[str, list] = {name: [] for name, _, _ in plan}
    commands = {}
    for r in range(rounds):
        # Round-robin (reversed every other round), so that a change of the machine's load over the run falls
        # on every row alike.
        for name, kind, method in plan if r % 2 == 0 else plan[::-1]:
            cmd, env = _row_command(kind, method, common, act_inputs, num_workers)
            commands[name] = " ".join(cmd)
            print_fn(f"  [{r + 1}/{rounds}] {name}: lerobot-train, {steps} steps at batch {batch_size} ...")
            tag = re.sub(r"[^A-Za-z0-9_]+", "_", name).strip("_") + (f"_r{r + 1}" if rounds > 1 else "")
            t, wall = _train_row(tag, cmd, env, out, threads, warmup)
            timed[name] += t
            walls[name].append(wall)
            part = _summary(t, batch_size)
            print_fn(f"  [{r + 1}/{rounds}] {name}: {part['samples_per_s']:.1f} samples/s, {part['ms_per_step']:.1f} "
                     f"ms/step (update {part['update_ms']:.1f}, data {part['data_ms']:.1f})")  # fmt: skip
    rows = []
    for name, _, _ in plan:
        row = {"method": name, **_summary(timed[name], batch_size), "wall_s": walls[name], "command": commands[name]}
        row.update(_inference(name, inputs, outputs, threads))
        rows.append(row)
    by = {r["method"]: r for r in rows}
    ratios = {}
    if "baseline" in by and "sata" in by:
        ratios["sata_over_baseline_samples_per_s"] = by["sata"]["samples_per_s"] / by["baseline"]["samples_per_s"]
    for name in by:  # rows with fields set, e.g. sata[cpu_dtype=bfloat16_training]
        if "baseline" in by and name.startswith("sata["):
            ratios[f"{name}_over_baseline_samples_per_s"] = by[name]["samples_per_s"] / by["baseline"]["samples_per_s"]
    if "sata" in by and "tactile_flat" in by:
        ratios["sata_over_tactile_flat_ms_per_step"] = by["sata"]["ms_per_step"] / by["tactile_flat"]["ms_per_step"]
    if compare_act:
        ratios["vision_only_over_act_ms_per_step"] = (
            by["vision_only[resnet18]"]["ms_per_step"] / by["lerobot_act[resnet18]"]["ms_per_step"]
        )
        ratios["vision_only_over_act_bf16_ms_per_step"] = (
            by["vision_only[resnet18]"]["ms_per_step"] / by["lerobot_act[resnet18,bf16]"]["ms_per_step"]
        )
    return {
        "benchmark": "train",
        "environment": {**environment(), "torch_threads": threads, "loadavg_start": load_start, "loadavg": _loadavg()},
        "config": {
            "dataset": str(root),
            "frames": _frames(root),
            "steps": steps,
            "warmup": warmup,
            "batch_size": batch_size,
            "threads": threads,
            "num_workers": num_workers,
            "rounds": rounds,
            "out_dir": str(out),
            "timing": "lerobot-train log, mean of updt_s + data_s over the steps after the warm-up",
        },
        "rows": rows,
        "ratios": ratios,
    }


def _loadavg() -> list[float] | None:
    try:
        return list(os.getloadavg())
    except OSError:
        return None


def _frames(root: Path) -> int | None:
    try:
        return json.loads((root / "meta/info.json").read_text())["total_frames"]
    except (OSError, ValueError, KeyError):
        return None


def _fmt_load(load) -> str:
    return " ".join(f"{x:.2f}" for x in load) if load else "?"


def format_table(result: dict) -> str:
    head = (f"{'method':<24} {'samples/s':>10} {'ms/step':>9} {'median':>8} {'update':>8} {'data':>7} "
            f"{'infer_ms':>9} {'ens_ms':>7}")  # fmt: skip
    lines = [head]
    for r in result["rows"]:
        lines.append(f"{r['method']:<24} {r['samples_per_s']:>10.1f} {r['ms_per_step']:>9.1f} "
                     f"{r['ms_per_step_median']:>8.1f} {r['update_ms']:>8.1f} {r['data_ms']:>7.1f} "
                     f"{r['infer_ms']:>9.2f} {r['ensemble_ms']:>7.2f}")  # fmt: skip
    for k, v in result["ratios"].items():
        lines.append(f"{k}: {v:.3f}")
    c, env = result["config"], result["environment"]
    load = env.get("loadavg")
    lines.append(f"batch {c['batch_size']}, {c['rounds']} round(s) of {c['steps']} steps ({c['warmup']} warm-up), "
                 f"{c['frames']} frames, "
                 f"{c['threads']} thread(s), {c['num_workers']} worker(s), torch {env['torch']}, "
                 f"load average {_fmt_load(env.get('loadavg_start'))} at the start, {_fmt_load(load)} at the end, "
                 f"{env['processor']}")  # fmt: skip
    return "\n".join(lines)
