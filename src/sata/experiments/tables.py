"""Tables I and II of the paper, the transfer table and the plots, built only from a benchmark's JSON files.

Reads ``<out>/runs/<task>/<method>/seed<k>/{config,eval,loss}.json`` (and ``<out>/transfer/...``) and writes
``<out>/tables/``: ``table1.md`` / ``.csv`` (per task SR / FC / Time of Vision-only, Tactile-Flat,
Tactile-Global and SaTA, plus the average, laid out like the paper's Table I), ``table2.md`` / ``.csv`` (the
ablation), ``transfer.md`` / ``.csv``, ``failures.md`` / ``.csv`` (how the episodes ended and the graded
progress, per task and method), ``steps.md`` / ``.csv`` (success against training steps, where a run keeps
evaluations of other checkpoints under ``evals/``), ``pairs.md`` / ``.csv`` (every two methods of a task compared
episode by episode on the evaluation seeds they share: discordant episodes, a sign test, the paired difference
over training seeds), ``transfer_pairs.md`` / ``.csv`` (the same for the transfer runs' target region),
``sources.json`` (every cell -> the JSON files it was
computed from), ``success_rate.png`` and ``loss.png``.

Aggregation over seeds (each seed one run of ``eval_episodes`` episodes): a cell is the mean over seeds of
the per-seed value. Its 95% interval is Student's t over the seeds when there are two or more, and with one
seed the run's own interval (Wilson over episodes for SR and FC, t over successful episodes for time); the
CSV says which (``ci_kind``). Completion time averages the seeds that had a success; "-" when none had. A
missing run, or a cell with no run, shows as "-". The Average rows are the mean over tasks of the per-task
means (SR, FC); their time is "-" unless every task has one, as in the paper.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

from sata.eval.stats import end_event_counts, mean_interval, sign_test_p
from sata.utils.io import atomic_write_text

METHOD_NAMES = {
    "vision_only": "Vision Only",
    "tactile_flat": "Tactile Flat",
    "tactile_global": "Tactile Global",
    "sata": "SaTA (Ours)",
    "sata_concat": "w/o FiLM",
    "sata_raw_pose": "w/o Fourier",
    "sata_world": "World Frame",
}
TABLE1_METHODS = ("vision_only", "tactile_flat", "tactile_global", "sata")
TABLE2_METHODS = ("sata", "sata_concat", "sata_raw_pose", "sata_world")
TABLE2_NAMES = {"sata": "SaTA (Full)"}
METHOD_ORDER = TABLE1_METHODS + tuple(m for m in TABLE2_METHODS if m not in TABLE1_METHODS)  # plots, failures
TRANSFER_METHODS = ("sata", "sata_world", "tactile_global")
TASK_NAMES = {"card_slide": "Card Sliding", "usb_mate": "USB-C Mating", "usb_insert": "USB Insertion",
              "bulb_install": "Bulb Installation"}  # fmt: skip
# The paper's row order (usb_mate is its USB-C row); the one-handed usb_insert and other tasks follow.
TASK_ORDER = ("card_slide", "usb_mate", "bulb_install", "usb_insert")
METRICS = (("success_rate", "SR (%)"), ("first_contact_success_rate", "FC (%)"), ("completion_time_s", "Time (s)"))


def _nan(x) -> float:
    return math.nan if x is None else float(x)


def load_runs(out: str | Path, experiment: str = "main") -> list[dict]:
    """Every finished run (an ``eval.json``) under ``<out>/runs`` (``<out>/transfer``): its config, its
    evaluations and the paths, relative to ``out``."""
    out = Path(out)
    top = out / ("runs" if experiment == "main" else experiment)
    runs = []
    for ev in sorted(top.glob("*/*/seed*/eval.json")):
        d = ev.parent
        cfg_path = d / "config.json"
        cfg = json.loads(cfg_path.read_text()) if cfg_path.exists() else {}
        task, method, seed = d.parent.parent.name, d.parent.name, int(d.name[4:])
        run = {"task": task, "method": method, "seed": seed, "config": cfg, "dir": d.relative_to(out).as_posix(),
               "evals": {"eval": json.loads(ev.read_text())}}  # fmt: skip
        src = d / "eval_source.json"
        if src.exists():
            run["evals"]["eval_source"] = json.loads(src.read_text())
        loss = d / "loss.json"
        if loss.exists():
            run["loss"] = json.loads(loss.read_text())
        # Other evaluations of the run (other checkpoints, pads blanked, more episodes): the steps table.
        run["other_evals"] = [{**json.loads(p.read_text()), "_source": p.relative_to(out).as_posix()}
                              for p in sorted((d / "evals").glob("*.json"))]  # fmt: skip
        runs.append(run)
    return runs


def aggregate(runs: list[dict], metric: str, region: str = "eval") -> dict:
    """One cell: mean over seeds of ``metric`` (rates as fractions), its 95% interval and its sources."""
    evs = [(r, r["evals"][region]) for r in runs if region in r["evals"]]
    sources = sorted(f"{r['dir']}/{region}.json" for r, _ in evs)
    values = [_nan(e.get(metric)) for _, e in evs]
    valid = [(v, e) for v, (_, e) in zip(values, evs, strict=True) if not math.isnan(v)]
    cell = {"mean": math.nan, "ci": [math.nan, math.nan], "n_seeds": len(valid),
            "seeds": sorted(r["seed"] for r, _ in evs), "episodes": sum(int(e.get("episodes", 0)) for _, e in evs),
            "sources": sources, "ci_kind": None}  # fmt: skip
    if not valid:
        return cell
    mean, lo, hi = mean_interval([v for v, _ in valid])
    if len(valid) >= 2:
        kind = "t over seeds"
        if metric != "completion_time_s":
            lo, hi = max(0.0, lo), min(1.0, hi)
    else:
        lo, hi = (_nan(x) for x in valid[0][1].get(f"{metric}_ci", [math.nan, math.nan]))
        kind = {"completion_time_s": "t over successful episodes", "progress": "t over episodes"}.get(
            metric, "wilson over episodes"
        )
    cell.update({"mean": mean, "ci": [lo, hi], "ci_kind": kind})
    return cell


def format_cell(cell: dict | None, metric: str, with_ci: bool = True) -> str:
    """Rates in percent with no decimals, times in seconds with one: ``45 [24, 68]``, ``12.7``, ``-``."""
    if cell is None or math.isnan(cell["mean"]):
        return "-"
    scale, fmt = (1.0, "{:.1f}") if metric == "completion_time_s" else (100.0, "{:.0f}")
    text = fmt.format(cell["mean"] * scale)
    lo, hi = cell["ci"]
    if with_ci and not (math.isnan(lo) or math.isnan(hi)):
        text += f" [{fmt.format(lo * scale)}, {fmt.format(hi * scale)}]"
    return text


def _ordered_tasks(tasks) -> list[str]:
    tasks = set(tasks)
    return [t for t in TASK_ORDER if t in tasks] + sorted(tasks - set(TASK_ORDER))


def _group(runs: list[dict]) -> dict[tuple[str, str], list[dict]]:
    groups: dict[tuple[str, str], list[dict]] = {}
    for r in runs:
        groups.setdefault((r["task"], r["method"]), []).append(r)
    return groups


def _markdown(header: list[str], rows: list[list[str]], align: list[str] | None = None) -> str:
    align = align or ["---"] * len(header)
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(align) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


CSV_FIELDS = ("table", "task", "metric", "method", "cell", "mean", "ci_low", "ci_high", "ci_kind", "n_seeds",
              "seeds", "episodes", "sources")  # fmt: skip


def _csv_row(table: str, task: str, metric: str, method: str, cell: dict | None, text: str) -> dict:
    cell = cell or {"mean": math.nan, "ci": [math.nan, math.nan], "ci_kind": None, "n_seeds": 0, "seeds": [],
                    "episodes": 0, "sources": []}  # fmt: skip
    num = lambda x: "" if math.isnan(x) else f"{x:.6g}"  # noqa: E731
    return {"table": table, "task": task, "metric": metric, "method": method, "cell": text,
            "mean": num(cell["mean"]), "ci_low": num(cell["ci"][0]), "ci_high": num(cell["ci"][1]),
            "ci_kind": cell["ci_kind"] or "", "n_seeds": cell["n_seeds"],
            "seeds": " ".join(map(str, cell["seeds"])), "episodes": cell["episodes"],
            "sources": " ".join(cell["sources"])}  # fmt: skip


def _to_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=CSV_FIELDS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def _notes(runs: list[dict]) -> str:
    """What the runs are: their preset (and what it scales down) and the values the runs actually used."""
    combos: dict[tuple, list[str]] = {}
    for r in runs:
        c = r["config"]
        k = (c.get("preset"), c.get("scaled_down") or "", c.get("demos"), c.get("epochs"), c.get("steps"),
             c.get("batch_size"), c.get("lr"), c.get("eval_episodes"), json.dumps(c.get("eval_env_overrides") or {}),
             c.get("size"))  # fmt: skip
        combos.setdefault(k, []).append(r["dir"])
    lines = []
    for (name, scaled, demos, epochs, steps, batch, lr, episodes, ev, size), dirs in sorted(combos.items(), key=str):
        text = f"Preset `{name}`" + (f" (its defaults scale the paper's recipe down: {scaled})" if scaled else "")
        text += (f"; these {len(dirs)} runs used {demos} demonstrations per task, {steps} steps "
                 f"({epochs:.3g} epochs) at batch {batch}, Adam lr {lr:g}, policy size `{size}`, {episodes} "
                 "evaluation episodes per run"
                 if steps is not None and epochs is not None else f"; {len(dirs)} runs")  # fmt: skip
        if ev != "{}":
            text += f", evaluation env overrides `{ev}`"
        lines.append(text + ".")
    chosen = [r for r in runs if _chosen_by_rollouts(r)]
    averaged = [r for r in runs if r["config"].get("average") and not _chosen_by_rollouts(r)]
    if chosen or averaged:
        text = "Checkpoints:"
        if chosen:
            steps = ", ".join(f"{r['dir'].split('/', 1)[-1]} {_reported_step(r):,}" for r in chosen)
            text += (f" {len(chosen)} of {len(runs)} runs report the checkpoint chosen by rollouts on validation "
                     f"seeds (`selection/select.json` of each run; step: {steps});")  # fmt: skip
        if averaged:
            groups = sorted({str([s["step"] for s in r["config"]["average"]["sources"]]) for r in averaged})
            text += (f" {len(averaged)} of {len(runs)} runs report the uniform average of their checkpoints at steps "
                     f"{' or '.join(groups)} (`sata average`, fixed in advance);")  # fmt: skip
        rest = len(runs) - len(chosen) - len(averaged)
        lines.append((text + (f" {rest} their last step, fixed in advance" if rest else "")).rstrip(";") + ".")
    lines.append("Cells: mean over seeds; in brackets the 95% interval (t over seeds with two or more seeds, the "
                 "run's own Wilson/t interval with one; `ci_kind` in the CSV). `-`: no run, or no success for "
                 "the time. Every cell's JSON files are listed in `sources.json` and in the CSV.")  # fmt: skip
    return "\n".join(f"- {x}" for x in lines) + "\n"


def _chosen_by_rollouts(run: dict) -> bool:
    """Whether the run's reported checkpoint was chosen by validation rollouts (``sata benchmark``'s
    ``eval.json`` says so; a packed run's ``config.json`` does)."""
    return bool(run["evals"]["eval"].get("checkpoint")) or str(run["config"].get("checkpoint", "")).startswith("chosen")


def _reported_step(run: dict) -> int:
    """The training step of the reported checkpoint (``train_step`` of a benchmark's eval.json; a packed
    run's ``checkpoint_step``)."""
    return int(run["evals"]["eval"].get("train_step") or run["config"].get("checkpoint_step") or 0)


def table1(runs: list[dict]) -> tuple[str, list[dict], dict]:
    """(markdown, csv rows, sources) of Table I: tasks x {SR, FC, Time} rows, the four methods as columns."""
    groups = _group(runs)
    tasks = _ordered_tasks(t for t, m in groups if m in TABLE1_METHODS)
    header = ["Task", "Metric", *(METHOD_NAMES[m] for m in TABLE1_METHODS)]
    rows, csv_rows, sources = [], [], {}
    per_task: dict[tuple[str, str, str], dict] = {}
    for task in tasks:
        for i, (metric, label) in enumerate(METRICS):
            row = [TASK_NAMES.get(task, task) if i == 0 else "", label]
            for m in TABLE1_METHODS:
                cell = aggregate(groups[(task, m)], metric) if (task, m) in groups else None
                per_task[(task, metric, m)] = cell
                text = format_cell(cell, metric)
                row.append(text)
                csv_rows.append(_csv_row("table1", task, metric, m, cell, text))
                sources[f"table1/{task}/{metric}/{m}"] = cell["sources"] if cell else []
            rows.append(row)
    if tasks:
        for i, (metric, label) in enumerate(METRICS):
            row = ["Average" if i == 0 else "", label]
            for m in TABLE1_METHODS:
                cells = [per_task[(t, metric, m)] for t in tasks]
                ok = all(c is not None and not math.isnan(c["mean"]) for c in cells)
                if ok:
                    mean = sum(c["mean"] for c in cells) / len(cells)
                    cell = {"mean": mean, "ci": [math.nan, math.nan], "ci_kind": "mean over tasks",
                            "n_seeds": min(c["n_seeds"] for c in cells),
                            "seeds": sorted({s for c in cells for s in c["seeds"]}),
                            "episodes": sum(c["episodes"] for c in cells),
                            "sources": sorted(s for c in cells for s in c["sources"])}  # fmt: skip
                else:
                    cell = None
                text = format_cell(cell, metric, with_ci=False)
                row.append(text)
                csv_rows.append(_csv_row("table1", "average", metric, m, cell, text))
                sources[f"table1/average/{metric}/{m}"] = cell["sources"] if cell else []
            rows.append(row)
    md = "## Table I: main results\n\n" + _markdown(header, rows, ["---", "---"] + ["---:"] * len(TABLE1_METHODS))
    return md, csv_rows, sources


def table2(runs: list[dict]) -> tuple[str, list[dict], dict]:
    """(markdown, csv rows, sources) of Table II: one block per task that has an ablation run."""
    groups = _group(runs)
    ablations = [m for m in TABLE2_METHODS if m != "sata"]
    tasks = _ordered_tasks(t for t, m in groups if m in ablations)
    md, csv_rows, sources = "## Table II: ablation\n\n", [], {}
    if not tasks:
        md += "No ablation runs.\n"
    for task in tasks:
        rows = []
        for m in TABLE2_METHODS:
            row = [TABLE2_NAMES.get(m, METHOD_NAMES[m])]
            for metric, _ in METRICS:
                cell = aggregate(groups[(task, m)], metric) if (task, m) in groups else None
                text = format_cell(cell, metric)
                row.append(text)
                csv_rows.append(_csv_row("table2", task, metric, m, cell, text))
                sources[f"table2/{task}/{metric}/{m}"] = cell["sources"] if cell else []
            rows.append(row)
        md += f"### {TASK_NAMES.get(task, task)}\n\n" + _markdown(
            ["Configuration", *(label for _, label in METRICS)], rows, ["---", "---:", "---:", "---:"]
        ) + "\n"  # fmt: skip
    return md, csv_rows, sources


def transfer_table(runs: list[dict]) -> tuple[str, list[dict], dict]:
    """Trained with the task in one region of the arm's base frame, evaluated there (source) and in another
    (target): the arm's start posture on the grasp tasks, its base on card_slide (``plan.transfer_regions``)."""
    groups = _group(runs)
    tasks = _ordered_tasks(t for t, _ in groups)
    md, csv_rows, sources = "## Transfer: the task moved in the arm's frame\n\n", [], {}
    if not tasks:
        md += "No transfer runs.\n"
    methods = [m for m in TRANSFER_METHODS if any(k[1] == m for k in groups)]
    methods += sorted({m for _, m in groups} - set(methods))
    for task in tasks:
        example = next(r for (t, _), rs in groups.items() if t == task for r in rs)
        cfg = example["config"]
        md += (f"### {TASK_NAMES.get(task, task)}\n\nTrained with `{cfg.get('collect_env_overrides')}`; "
               f"source = evaluated there, target = evaluated with `{cfg.get('eval_env_overrides')}`.\n\n")  # fmt: skip
        rows = []
        for m in methods:
            row = [METHOD_NAMES.get(m, m)]
            for region in ("eval_source", "eval"):
                for metric in ("success_rate", "first_contact_success_rate", "progress"):
                    cell = aggregate(groups[(task, m)], metric, region) if (task, m) in groups else None
                    text = format_cell(cell, metric)
                    row.append(text)
                    name = f"{metric}@{'source' if region == 'eval_source' else 'target'}"
                    csv_rows.append(_csv_row("transfer", task, name, m, cell, text))
                    sources[f"transfer/{task}/{name}/{m}"] = cell["sources"] if cell else []
            drop, drop_text = _transfer_drop(groups.get((task, m), []))
            row += drop_text
            csv_rows.append(_csv_row("transfer", task, "success_rate target - source", m, drop, drop_text[0]))
            sources[f"transfer/{task}/success_rate target - source/{m}"] = drop["sources"] if drop else []
            rows.append(row)
        md += _markdown(["Method", "SR source (%)", "FC source (%)", "Progress source (%)", "SR target (%)",
                         "FC target (%)", "Progress target (%)", "SR target - source (points)",
                         "only source / only target (sign test p)"],
                        rows, ["---"] + ["---:"] * 8) + "\n"  # fmt: skip
    if tasks:
        md += ("`SR target - source`: the mean over training seeds of each seed's target rate minus its source rate, "
               "with Student's t interval over the seeds (two or more). The last column pairs the two regions "
               "episode by episode (the same evaluation seed draws the same offset around each region's "
               "nominal start): episodes won only at the source and only at the target, pooled over the "
               "training seeds, and the two-sided sign test on them.\n")
    return md, csv_rows, sources


def _transfer_drop(runs: list[dict]) -> tuple[dict | None, list[str]]:
    """(cell, [difference text, paired text]) of a method's change from source to target region: the per-seed
    difference in success rate averaged over seeds, and the episodes won in only one region."""
    pairs = [(r, r["evals"]["eval_source"], r["evals"]["eval"]) for r in runs
             if "eval_source" in r["evals"] and r["evals"]["eval"].get("success_rate") is not None
             and r["evals"]["eval_source"].get("success_rate") is not None]  # fmt: skip
    if not pairs:
        return None, ["-", "-"]
    diffs = [float(tgt["success_rate"]) - float(src["success_rate"]) for _, src, tgt in pairs]
    mean, lo, hi = mean_interval(diffs)
    if len(diffs) < 2:
        lo = hi = math.nan
    text = f"{100 * mean:+.1f}" + ("" if math.isnan(lo) else f" [{100 * lo:+.1f}, {100 * hi:+.1f}]")
    discordant = [d for _, src, tgt in pairs if (d := _discordant(src, tgt)) is not None]
    only_src, only_tgt = sum(d[0] for d in discordant), sum(d[1] for d in discordant)
    paired_text = f"{only_src} / {only_tgt} ({sign_test_p(only_src, only_tgt):.2g})" if discordant else "-"
    srcs = sorted(f"{r['dir']}/{n}.json" for r, _, _ in pairs for n in ("eval_source", "eval"))
    cell = {"mean": mean, "ci": [lo, hi], "ci_kind": "t over seeds" if len(diffs) >= 2 else None,
            "n_seeds": len(diffs), "seeds": sorted(r["seed"] for r, _, _ in pairs),
            "episodes": sum(int(t.get("episodes", 0)) for _, _, t in pairs), "sources": srcs}  # fmt: skip
    return cell, [text, paired_text]


def _end_events(ev: dict) -> dict[str, int] | None:
    """event -> count of one evaluation: its ``end_events``, else counted from its episode records."""
    if "end_events" in ev:
        return {str(k): int(v) for k, v in ev["end_events"].items()}
    return end_event_counts(ev.get("episode_records") or [])


def failure_table(runs: list[dict]) -> tuple[str, list[dict], dict]:
    """(markdown, csv rows, sources) of the failure modes (the paper's "Failure Mode Analysis"): per task and
    method, how the evaluation episodes ended, in percent of the episodes pooled over seeds, and the graded
    progress (mean over seeds, with its interval)."""
    groups = _group(runs)
    tasks = _ordered_tasks(t for t, _ in groups)
    md, csv_rows, sources = "## Failure modes and progress\n\n", [], {}
    if not tasks:
        md += "No runs.\n"
    for task in tasks:
        methods = [m for m in METHOD_ORDER if (task, m) in groups] + sorted(
            {m for t, m in groups if t == task} - set(METHOD_ORDER)
        )
        counts: dict[str, dict[str, int]] = {}
        for m in methods:
            total: dict[str, int] = {}
            for r in groups[(task, m)]:
                for k, v in (_end_events(r["evals"]["eval"]) or {}).items():
                    total[k] = total.get(k, 0) + v
            counts[m] = total
        events = sorted({k for c in counts.values() for k in c}, key=lambda k: (k != "success", k == "timeout", k))
        rows = []
        for m in methods:
            cell = aggregate(groups[(task, m)], "progress")
            text = format_cell(cell, "progress")
            row = [METHOD_NAMES.get(m, m), text]
            csv_rows.append(_csv_row("failures", task, "progress", m, cell, text))
            srcs = sorted(f"{r['dir']}/eval.json" for r in groups[(task, m)])
            sources[f"failures/{task}/progress/{m}"] = srcs
            n = sum(counts[m].values())
            for k in events:
                share = counts[m].get(k, 0) / n if n else math.nan
                ev_cell = {"mean": share, "ci": [math.nan, math.nan], "n_seeds": len(groups[(task, m)]),
                           "seeds": sorted(r["seed"] for r in groups[(task, m)]), "episodes": n, "sources": srcs,
                           "ci_kind": "pooled over episodes"}  # fmt: skip
                ev_text = "-" if not n else f"{100 * share:.0f}"
                row.append(ev_text)
                csv_rows.append(_csv_row("failures", task, f"end_event={k}", m, ev_cell, ev_text))
                sources[f"failures/{task}/end_event={k}/{m}"] = srcs
            rows.append(row)
        md += f"### {TASK_NAMES.get(task, task)}\n\n" + _markdown(
            ["Method", "Progress (%)", *(f"{k} (%)" for k in events)], rows, ["---"] + ["---:"] * (1 + len(events))
        ) + "\n"  # fmt: skip
    md += ("Progress: the largest fraction of the task an episode got done (`info['progress']`, docs/envs.md), "
           "mean over seeds with its interval. Event columns: how the episodes ended, in percent of all "
           "evaluation episodes of the method (seeds pooled).\n")  # fmt: skip
    return md, csv_rows, sources


def _checkpoint_step(ev: dict) -> int | None:
    """The training step of the checkpoint an evaluation rolled out (``.../<step>/pretrained_model``)."""
    name = Path(str(ev.get("policy_path", ""))).parent.name
    return int(name) if name.isdigit() else None


def _outcomes(ev: dict) -> dict[int, bool]:
    """evaluation seed -> success, from the episode records (or, without them, nothing)."""
    return {int(r["seed"]): bool(r["is_success"]) for r in ev.get("episode_records") or []}


def _discordant(ea: dict, eb: dict) -> tuple[int, int, int] | None:
    """(episodes only A won, only B won, common episodes) of two evaluations on the evaluation seeds both rolled
    out; None unless they share episodes under the same inference settings and seed range."""
    if ea.get("inference") != eb.get("inference") or ea.get("seed_range") != eb.get("seed_range"):
        return None
    oa, ob = _outcomes(ea), _outcomes(eb)
    common = set(oa) & set(ob)
    if not common:
        return None
    return sum(oa[k] and not ob[k] for k in common), sum(ob[k] and not oa[k] for k in common), len(common)


# The sensor ablations of ``sata eval`` (``--blank-tactile``, ``--blank-cameras``): the steps table's row label ->
# the suffix of its CSV metric ("" for the inputs as trained; pads blanked keeps its earlier "+blanked").
ABLATIONS = {"": "", "pads blanked": "+blanked", "cameras blanked": "+cameras_blanked",
             "pads and cameras blanked": "+all_blanked"}  # fmt: skip


def _ablation(ev: dict) -> str:
    """Which inputs an evaluation blanked, as an ABLATIONS label."""
    pads, cams = ev.get("blank_tactile") is not None, ev.get("blank_cameras") is not None
    return {(False, False): "", (True, False): "pads blanked", (False, True): "cameras blanked",
            (True, True): "pads and cameras blanked"}[(pads, cams)]  # fmt: skip


def _env_change(ev: dict, final: dict) -> str:
    """The task-config overrides in which an evaluation differs from the run's final one (e.g. the base moved
    for a transfer probe), as ``key=value`` text; "" when it ran on the same variant."""
    a, b = ev.get("env_overrides") or {}, final.get("env_overrides") or {}
    changed = sorted(k for k in {*a, *b} if a.get(k, "default") != b.get(k, "default"))
    return " ".join(f"{k}={json.dumps(a[k], separators=(', ', ':')) if k in a else 'default'}" for k in changed)


def steps_table(runs: list[dict]) -> tuple[str, list[dict], dict]:
    """(markdown, csv rows, sources) of success against training steps (the ladder's rung 2): every evaluation
    of a run (``eval.json`` and ``evals/*.json``) by the step of its checkpoint, the inputs as trained or blanked
    (``--blank-tactile``, ``--blank-cameras``: one row each) and on the task variant of the final evaluation or
    another (an ``--env`` override it does not share, e.g. the base moved: a row of its own, named by the
    override), with the final evaluation's inference setting and seed range; evaluations of one checkpoint, one
    variant and disjoint evaluation seeds are pooled. Cells: successes /
    episodes per seed; the mean row averages the per-seed rates over the seeds evaluated at that step."""
    groups = _group(runs)
    md, csv_rows, sources = "## Success against training steps\n\n", [], {}
    blocks = []
    for task in _ordered_tasks(t for t, _ in groups):
        methods = [m for m in METHOD_ORDER if (task, m) in groups] + sorted(
            {m for t, m in groups if t == task} - set(METHOD_ORDER)
        )
        for m in methods:
            variants: dict[tuple[str, str], dict] = {}  # (env change, ablation) -> seed -> step -> cell
            for r in groups[(task, m)]:
                final = r["evals"]["eval"]
                evs = [{**final, "_source": f"{r['dir']}/eval.json"}, *r.get("other_evals", [])]
                for ev in evs:
                    step = _checkpoint_step(ev)
                    if (step is None or ev.get("inference") != final.get("inference")
                            or ev.get("seed_range") != final.get("seed_range")):  # fmt: skip
                        continue
                    per_seed = variants.setdefault((_env_change(ev, final), _ablation(ev)), {})
                    outcomes, srcs = per_seed.setdefault(r["seed"], {}).setdefault(step, ({}, []))
                    new = {k: v for k, v in _outcomes(ev).items() if k not in outcomes}
                    if new:
                        outcomes.update(new)
                        srcs.append(ev["_source"])
            order = list(ABLATIONS)  # the final evaluation's variant ("") first, then each by name
            for env, blanked in sorted(variants, key=lambda k: (k[0], order.index(k[1]))):
                blocks.append((task, m, blanked, env, variants[(env, blanked)]))
    if not blocks:
        return md + "No evaluations of saved checkpoints.\n", csv_rows, sources
    for task in _ordered_tasks({b[0] for b in blocks}):
        tb = [b for b in blocks if b[0] == task]
        steps = sorted({s for b in tb for ps in b[4].values() for s in ps})
        rows = []
        for _, m, blanked, env, per_seed in tb:
            name = ", ".join(x for x in (METHOD_NAMES.get(m, m), blanked, env) if x)
            for seed in sorted(per_seed):
                row = [name, str(seed)]
                for s in steps:
                    o = per_seed[seed].get(s, ({}, []))[0]
                    row.append(f"{sum(o.values())}/{len(o)}" if o else "")
                rows.append(row)
            row = [name, "mean"]
            for s in steps:
                rates = [sum(ps[s][0].values()) / len(ps[s][0]) for ps in per_seed.values() if ps.get(s, ({},))[0]]
                srcs = sorted(x for ps in per_seed.values() if s in ps for x in ps[s][1])
                cell = {"mean": sum(rates) / len(rates) if rates else math.nan, "ci": [math.nan, math.nan],
                        "n_seeds": len(rates), "seeds": sorted(k for k, ps in per_seed.items() if s in ps),
                        "episodes": sum(len(ps[s][0]) for ps in per_seed.values() if s in ps), "sources": srcs,
                        "ci_kind": None}  # fmt: skip
                text = "" if not rates else f"{100 * cell['mean']:.0f} ({len(rates)})"
                row.append(text)
                metric = f"success_rate@step{s}" + ABLATIONS[blanked] + (f"+env:{env.replace(' ', '')}" if env else "")
                csv_rows.append(_csv_row("steps", task, metric, m, cell, text))
                sources[f"steps/{task}/{metric}/{m}"] = srcs
            rows.append(row)
        md += f"### {TASK_NAMES.get(task, task)}\n\n" + _markdown(
            ["Method", "Seed", *(f"{s:,}" for s in steps)], rows, ["---", "---"] + ["---:"] * len(steps)
        ) + "\n"  # fmt: skip
    md += ("Cells: successes / evaluation episodes of each training seed's checkpoint at that step; `mean`: "
           "the per-seed success rates (%) averaged over the seeds evaluated there (their number in brackets).\n")
    return md, csv_rows, sources


def paired_table(runs: list[dict], title: str = "Paired comparisons (episode by episode, same evaluation seeds)",
                 table: str = "pairs") -> tuple[str, list[dict], dict]:
    """(markdown, csv rows, sources) of the methods compared episode by episode: for every two methods of a
    task, on each training seed both have, the final evaluations' common evaluation seeds (same inference and
    seed range, from the episode records), how many episodes only A won and only B won; pooled over the
    training seeds, the two-sided sign test on those discordant episodes; and the per-seed difference in SR,
    averaged over the seeds with its t interval (the paired comparison over training seeds)."""
    groups = _group(runs)
    md, csv_rows, sources = f"## {title}\n\n", [], {}
    any_rows = False
    # A is SaTA against every other method, then each baseline against those with less (Table I's order
    # reversed), then the ablations: differences read "A - B".
    order = ("sata", *reversed([m for m in TABLE1_METHODS if m != "sata"]), *TABLE2_METHODS[1:])
    for task in _ordered_tasks(t for t, _ in groups):
        methods = [m for m in order if (task, m) in groups] + sorted({m for t, m in groups if t == task} - set(order))
        rows = []
        for i, a in enumerate(methods):
            for b in methods[i + 1:]:
                ra = {r["seed"]: r for r in groups[(task, a)]}
                rb = {r["seed"]: r for r in groups[(task, b)]}
                per_seed, diffs, srcs = [], [], []
                for seed in sorted(set(ra) & set(rb)):
                    d = _discordant(ra[seed]["evals"]["eval"], rb[seed]["evals"]["eval"])
                    if d is None:
                        continue
                    only_a, only_b, n = d
                    per_seed.append((seed, only_a, only_b, n))
                    diffs.append((only_a - only_b) / n)  # SR(A) - SR(B) on the common episodes
                    srcs += [f"{ra[seed]['dir']}/eval.json", f"{rb[seed]['dir']}/eval.json"]
                if not per_seed:
                    continue
                n_a, n_b = sum(x[1] for x in per_seed), sum(x[2] for x in per_seed)
                p = sign_test_p(n_a, n_b)
                mean, lo, hi = mean_interval(diffs)
                diff = f"{100 * mean:+.1f}"
                if not (math.isnan(lo) or math.isnan(hi)):
                    diff += f" [{100 * lo:+.1f}, {100 * hi:+.1f}]"
                rows.append([METHOD_NAMES.get(a, a), METHOD_NAMES.get(b, b),
                             ", ".join(f"{s}: {x}/{y} of {n}" for s, x, y, n in per_seed),
                             str(n_a), str(n_b), f"{p:.2g}", diff])  # fmt: skip
                cell = {"mean": mean, "ci": [lo, hi], "ci_kind": "t over seeds" if len(diffs) >= 2 else None,
                        "n_seeds": len(diffs), "seeds": [x[0] for x in per_seed],
                        "episodes": sum(x[3] for x in per_seed), "sources": srcs}  # fmt: skip
                key = f"{a} vs {b}"
                csv_rows.append(_csv_row(table, task, "success_rate difference", key, cell, diff))
                csv_rows.append(_csv_row(table, task, "sign test p", key,
                                         {**cell, "mean": p, "ci": [math.nan, math.nan], "ci_kind": None},
                                         f"{n_a}/{n_b}"))  # fmt: skip
                sources[f"{table}/{task}/{key}"] = srcs
        if rows:
            any_rows = True
            md += f"### {TASK_NAMES.get(task, task)}\n\n" + _markdown(
                ["A", "B", "per training seed: only A / only B of common episodes", "only A", "only B",
                 "sign test p", "SR A - B (points) [t over seeds]"],
                rows, ["---", "---", "---", "---:", "---:", "---:", "---:"]) + "\n"  # fmt: skip
    if not any_rows:
        return md + "No two methods share evaluation episodes.\n", csv_rows, sources
    md += ("An episode is one evaluation seed rolled out by both methods' runs of one training seed. `only A`: "
           "episodes A won and B lost, pooled over the training seeds; the sign test (McNemar's exact) asks "
           "whether the discordant episodes split unevenly. It treats episodes as independent, so it does not "
           "see how much training seeds differ; the last column does: the mean over training seeds of the "
           "per-seed difference in success rate, with Student's t interval over those seeds (two or more).\n")
    return md, csv_rows, sources


# ------------------------------------------------------------------------------------------------
# plots


def plot_success(runs: list[dict], path: Path, title: str = "Success rate (95% interval)",
                 metric: str = "success_rate") -> Path | None:  # fmt: skip
    """Grouped bars: success rate (or another rate, e.g. ``progress``) per method and task, with the cells'
    intervals as error bars."""
    if not runs:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups = _group(runs)
    tasks = _ordered_tasks(t for t, _ in groups)
    methods = [m for m in METHOD_ORDER if any(k[1] == m for k in groups)] + sorted(
        {m for _, m in groups} - set(METHOD_ORDER)
    )
    fig, ax = plt.subplots(figsize=(1.6 + 1.4 * len(tasks) * max(1, len(methods)) / 3, 3.2))
    width = 0.8 / max(1, len(methods))
    for j, m in enumerate(methods):
        xs, ys, lo, hi = [], [], [], []
        for i, t in enumerate(tasks):
            if (t, m) not in groups:
                continue
            c = aggregate(groups[(t, m)], metric)
            if math.isnan(c["mean"]):
                continue
            xs.append(i + (j - (len(methods) - 1) / 2) * width)
            ys.append(100 * c["mean"])
            a, b = c["ci"]
            lo.append(0 if math.isnan(a) else max(0.0, 100 * (c["mean"] - a)))  # intervals from older runs may
            hi.append(0 if math.isnan(b) else max(0.0, 100 * (b - c["mean"])))  # miss the mean by a rounding error
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=2, label=METHOD_NAMES.get(m, m))
    ax.set_xticks(range(len(tasks)), [TASK_NAMES.get(t, t) for t in tasks])
    ax.set_ylim(0, 105)
    ax.set_ylabel(f"{metric.replace('_', ' ')} (%)")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_loss(runs: list[dict], path: Path) -> Path | None:
    """Training loss against step, one panel per task, one line per (method, seed)."""
    runs = [r for r in runs if r.get("loss", {}).get("steps")]
    if not runs:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = _ordered_tasks({r["task"] for r in runs})
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.2), squeeze=False)
    colors = {m: f"C{i}" for i, m in enumerate(METHOD_NAMES)}
    for ax, task in zip(axes[0], tasks, strict=True):
        seen = set()
        for r in sorted((r for r in runs if r["task"] == task), key=lambda r: (r["method"], r["seed"])):
            label = None if r["method"] in seen else METHOD_NAMES.get(r["method"], r["method"])
            seen.add(r["method"])
            ax.plot(r["loss"]["steps"], r["loss"]["loss"], color=colors.get(r["method"]), alpha=0.8, label=label)
        ax.set_yscale("log")
        ax.set_xlabel("training step")
        ax.set_ylabel("loss (L1 + KL weight x KL)")
        ax.set_title(TASK_NAMES.get(task, task))
        ax.legend(fontsize=7)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------------


def build(out: str | Path, plots: bool = True) -> dict:
    """Writes every table, ``sources.json`` and the plots into ``<out>/tables``; returns their paths."""
    out = Path(out)
    tdir = out / "tables"
    main, transfer = load_runs(out, "main"), load_runs(out, "transfer")
    written: dict[str, str] = {}
    sources: dict[str, list[str]] = {}
    notes = _notes(main + transfer)
    for name, (md, rows, src), have in (
        ("table1", table1(main), main),
        ("table2", table2(main), main),
        ("transfer", transfer_table(transfer), transfer),
        ("failures", failure_table(main), main),
        ("steps", steps_table(main), [r for r in main if r.get("other_evals")]),
        ("pairs", paired_table(main), [r for r in main if r["evals"]["eval"].get("episode_records")]),
        ("transfer_pairs",
         paired_table(transfer, "Transfer: paired comparisons in the target region", "transfer_pairs"),
         [r for r in transfer if r["evals"]["eval"].get("episode_records")]),
    ):
        if not have and name != "table1":
            continue
        written[f"{name}.md"] = str(atomic_write_text(tdir / f"{name}.md", md + "\n" + notes))
        written[f"{name}.csv"] = str(atomic_write_text(tdir / f"{name}.csv", _to_csv(rows)))
        sources.update(src)
    written["sources.json"] = str(atomic_write_text(tdir / "sources.json", json.dumps(sources, indent=1) + "\n"))
    if plots:
        jobs = (
            ("success_rate.png", lambda p: plot_success(main, p)),
            ("progress.png", lambda p: plot_success(main, p, "Graded progress (95% interval)", "progress")),
            ("loss.png", lambda p: plot_loss(main, p)),
            ("transfer_success_rate.png", lambda p: plot_success(transfer, p, "Transfer: target region")),
        )
        for name, fn in jobs:
            if p := fn(tdir / name):
                written[name] = str(p)
    return written
