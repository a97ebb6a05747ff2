"""The ablation of Table S1: five variants over N seeds, mean ± SD.

Each (variant, seed) trains into ``OUT/<variant>/seed_<s>`` and is evaluated
on the test split (``eval_test.json`` beside the checkpoint); a finished one
is kept when the command runs again, so an interrupted ablation resumes, but
only when it was made with the settings and on the dataset asked for (else
it is refused before anything trains). Runs are independent, so several
processes may each train some of them (``--variant V --seed S``); each
command, and ``report``, tabulates every finished run under OUT.
``OUT/ablation.json`` (mean, SD and every seed's value, also for the seen-
and unseen-object episodes, and under ``settings`` the config and dataset
the runs share and any setting they differ in), ``OUT/ablation.md`` (the
tables beside the paper's) and ``OUT/ablation.png`` (the same as bars)
summarise them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mtnet.data import format as fmt
from mtnet.evaluate import LABELS, METRICS, dataset_identity

VARIANTS = {
    "unaligned": "Unaligned MTNet",
    "no_distribution": "MTNet w/o distribution alignment",
    "no_representational": "MTNet w/o representational alignment",
    "no_relational": "MTNet w/o relational alignment",
    "none": "Aligned MTNet",
}
# Table S1 of the paper (its real VT dataset, five runs): mean, SD
PAPER_TABLE = {
    "unaligned": {"nrmse": (0.0576, 0.0023), "s_cossim": (0.1682, 0.0059), "t_iou": (0.0090, 0.0067), "w_f1": (0.0816, 0.0003), "s_ccc": (0.1397, 0.0001)},
    "no_distribution": {"nrmse": (0.0640, 0.0), "s_cossim": (0.2217, 0.0020), "t_iou": (0.0404, 0.0006), "w_f1": (0.0818, 0.0), "s_ccc": (0.1397, 0.0)},
    "no_representational": {"nrmse": (0.0101, 0.0), "s_cossim": (0.5921, 0.0010), "t_iou": (0.8669, 0.0007), "w_f1": (0.7364, 0.0021), "s_ccc": (0.9524, 0.0009)},
    "no_relational": {"nrmse": (0.0098, 0.0), "s_cossim": (0.6078, 0.0015), "t_iou": (0.8710, 0.0005), "w_f1": (0.7573, 0.0017), "s_ccc": (0.9553, 0.0004)},
    "none": {"nrmse": (0.0102, 0.0), "s_cossim": (0.6097, 0.0010), "t_iou": (0.8814, 0.0005), "w_f1": (0.7920, 0.0019), "s_ccc": (0.9664, 0.0007)},
}


def run_ablation(data, out, base, seeds=(0, 1, 2), variants=None, progress: bool = True) -> dict:
    """Train ``base`` (a TrainConfig) as every variant and seed, evaluate, tabulate
    every finished run under ``out`` (these and any made before)."""
    from mtnet.evaluate import evaluate
    from mtnet.train import train

    out = Path(out)
    variants = list(variants or VARIANTS)
    for variant in variants:  # before any run is trained: a typo must not cost the runs before it
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}; choose from {', '.join(VARIANTS)}")
    check_splits(data, base.model.k)
    dataset = dataset_identity(data)
    plan = [(out / variant / f"seed_{seed}", variant_config(base, variant, seed, data)) for variant in variants for seed in seeds]
    for run, cfg in plan:  # every reused run checked before the first one trains
        check_reused_run(run, cfg, dataset)
    for run, cfg in plan:
        done = run / "eval_test.json"
        if not done.exists():
            train(data, run, cfg, resume=True, progress=progress)
            evaluate(run, data, split="test", progress=progress, json_path=done)
    return write_summary(out, finished_runs(out))


def variant_config(base, variant: str, seed: int, data):
    """``base`` as ``variant`` and ``seed``, with the dataset's image size laid
    over it as :func:`mtnet.train.train` does, so it compares with a run's saved config."""
    import copy

    cfg = copy.deepcopy(base)
    cfg.seed = seed
    cfg.loss.ablate = variant
    image = fmt.read_manifest(data).get("image") or {}
    if isinstance(image.get("height"), int) and isinstance(image.get("width"), int):
        cfg.model.image_height, cfg.model.image_width = image["height"], image["width"]
    return cfg


def check_splits(data, k: int) -> None:
    """Refuse, before anything trains, a dataset whose train or test split has
    no episode of one window's ``k`` frames: each run trains on the one and is
    scored on the other, and would fail only after its training."""
    episodes = fmt.read_manifest(data)["episodes"]
    for split in ("train", "test"):
        # an entry without a frame count is taken as long enough (training or eval then tells)
        if not any(e.get("split") == split and e.get("frames", k) >= k for e in episodes):
            raise ValueError(f"{data}: no episode of split {split!r} has the {k} frames of one window, and every ablation run "
                             "trains on the train split and is scored on the test split; give a dataset with both")


def _differences(saved: dict, given: dict, keys=None) -> list[str]:
    from mtnet.train import setting_differences

    return setting_differences(saved, given, ("run", "asked"), keys)


def dataset_differences(saved: dict | None, given: dict) -> list[str]:
    """How the dataset a run was scored on (its ``eval_test.json``'s) differs
    from ``given``: by manifest digest where the run recorded one, else by path."""
    saved = saved or {}
    if saved.get("manifest_sha256"):
        if saved["manifest_sha256"] == given["manifest_sha256"]:
            return []  # the same dataset, wherever it now lies
        named = [k for k in ("name", "generator_version", "hand_identity", "episodes", "test_episodes", "path") if saved.get(k) != given.get(k)]
        return _differences({f"dataset.{k}": v for k, v in saved.items()}, {f"dataset.{k}": v for k, v in given.items()},
                            [f"dataset.{k}" for k in named or ["manifest_sha256"]])
    # a run scored before the identity was recorded: its path (as given then) is all there is
    return [] if saved.get("path") and Path(saved["path"]).resolve() == Path(given["path"]) else _differences(
        {"dataset.path": saved.get("path")}, {"dataset.path": given["path"]})


def run_dataset(evaluated: dict) -> dict:
    """The dataset identity an ``eval_test.json`` holds (only its path, for an older one)."""
    return evaluated.get("dataset") or {"path": evaluated.get("data")}


def check_reused_run(run: Path, cfg, dataset: dict) -> None:
    """Refuse a run in ``run`` made with settings other than ``cfg`` or (when
    finished) scored on another dataset: it would be kept, and tabulated as
    if it were the one asked for."""
    from mtnet.train import flat_config, saved_train_config

    saved = saved_train_config(run) if run.is_dir() else None
    differ = _differences(flat_config(saved), flat_config(cfg.to_dict())) if saved is not None else []
    if (run / "eval_test.json").exists():
        differ += dataset_differences(run_dataset(read_evaluation(run / "eval_test.json")), dataset)
    if differ:
        raise ValueError(f"{run} holds a run made otherwise than asked ({'; '.join(differ)}); `mtnet ablate` keeps a run only when "
                         "its --preset, --config, --steps and --data are those asked for: use another --out, or delete that run to train it again")


def read_evaluation(path: Path) -> dict:
    """A run's ``eval_test.json``, as ``mtnet eval`` wrote it; a ValueError naming the file
    when it is not JSON, or not an evaluation (a damaged or hand-edited file)."""
    from mtnet.io import read_json

    remedy = "delete it, and `mtnet ablate` scores that run again"
    try:
        evaluated = read_json(path)
    except ValueError as exc:
        raise ValueError(f"{exc}; {remedy}") from None
    bad = "not an object" if not isinstance(evaluated, dict) else next(
        (f"{m!r} is not a number" for m in METRICS if m in evaluated and not _is_metric(evaluated[m])), None)
    if bad is None and not any(m in evaluated for m in METRICS):
        bad = f"none of {', '.join(METRICS)}"
    if bad:
        raise ValueError(f"{path}: not an evaluation written by `mtnet eval` ({bad}); {remedy}")
    return evaluated


def _is_metric(v) -> bool:
    return v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))


def finished_runs(out) -> dict[str, dict[int, dict]]:
    """Every evaluated run under ``out``: variant -> seed -> its test metrics."""
    out = Path(out)
    results: dict[str, dict[int, dict]] = {}
    for variant in VARIANTS:
        for done in (out / variant).glob("seed_*/eval_test.json"):
            seed = done.parent.name.removeprefix("seed_")
            if seed.isdigit():
                results.setdefault(variant, {})[int(seed)] = read_evaluation(done)
    if not results:
        raise FileNotFoundError(f"{out}: no finished ablation run (OUT/<variant>/seed_<s>/eval_test.json); train some with `mtnet ablate` first")
    return {v: dict(sorted(runs.items())) for v, runs in results.items()}


# what may differ between the runs of one table: they are its rows and seeds
PER_RUN_KEYS = ("seed", "loss.ablate")


def pooled_settings(out, results: dict[str, dict[int, dict]]) -> dict:
    """The settings the tabulated runs share (``config``, flattened, and
    ``dataset``) and those they do not (``differ``: key -> run -> value).
    Runs may be copied in from elsewhere (docs/model.md, the ablation), so
    differences are listed, not refused."""
    from mtnet.train import flat_config, saved_train_config

    out = Path(out)
    configs, datasets, unrecorded = {}, {}, []
    for variant, runs in results.items():
        for seed, evaluated in runs.items():
            name = f"{variant}/seed_{seed}"
            saved = saved_train_config(out / variant / f"seed_{seed}")
            if saved is None:  # only its eval_test.json copied in: nothing to compare
                unrecorded.append(name)
            else:
                configs[name] = {k: v for k, v in flat_config(saved).items() if k not in PER_RUN_KEYS}
            datasets[name] = run_dataset(evaluated)
    missing = "(not recorded)"
    keys = sorted({k for c in configs.values() for k in c})
    differ = {k: {n: c.get(k, missing) for n, c in configs.items()} for k in keys
              if len({json.dumps(c.get(k, missing)) for c in configs.values()}) > 1}
    if unrecorded:
        differ["train_config"] = {n: missing for n in unrecorded}

    def data_key(d):  # by manifest digest where every run recorded one, else by path (all an older run recorded)
        if by_digest:
            return d["manifest_sha256"]
        return str(Path(d["path"]).resolve()) if d.get("path") else None

    by_digest = all(d.get("manifest_sha256") for d in datasets.values())
    same_data = len({data_key(d) for d in datasets.values()}) == 1
    if not same_data:
        differ["dataset.manifest_sha256" if by_digest else "dataset.path"] = {n: data_key(d) for n, d in datasets.items()}
    return {
        "config": {k: v for k, v in next(iter(configs.values()), {}).items() if k not in differ},
        "dataset": next(iter(datasets.values())) if same_data else None,
        "differ": differ,
    }


def settings_warning(settings: dict) -> str | None:
    """One line naming the settings the tabulated runs differ in, or None."""
    differ = settings.get("differ") or {}
    if not differ:
        return None
    return (f"warning: the tabulated runs differ in {', '.join(differ)} (ablation.md lists them); their means pool runs of "
            "different settings")


def write_summary(out, results: dict[str, dict[int, dict]]) -> dict:
    """``ablation.json``, ``ablation.md`` and ``ablation.png`` in ``out`` from variant -> seed -> metrics."""
    from mtnet.io import atomic_write_text
    from mtnet.plots import plot_ablation

    out = Path(out)
    summary = summarise({v: list(runs.values()) for v, runs in results.items()})
    for variant, runs in results.items():
        summary[variant]["seeds"] = list(runs)
    summary["settings"] = pooled_settings(out, results)
    atomic_write_text(out / "ablation.json", json.dumps(summary, indent=1))
    atomic_write_text(out / "ablation.md", ablation_table(summary))
    plot_ablation(summary, out / "ablation.png")
    return summary


GROUPS = {"unseen_objects": "unseen objects", "seen_objects": "seen objects"}  # sub-tables besides the whole split


def _mean_sd(runs: list[dict], metric: str) -> dict:
    values = np.array([r[metric] for r in runs if r.get(metric) is not None], dtype=float)
    return {
        "mean": float(values.mean()) if len(values) else None,
        "sd": float(values.std(ddof=1)) if len(values) > 1 else None,
        "values": [float(v) for v in values],  # one per seed, so a reader can see the spread
    }


def summarise(results: dict[str, list[dict]]) -> dict:
    """Mean, sample SD and the per-seed values of every metric, for the whole
    split and for its seen- and unseen-object episodes."""
    summary = {}
    for variant, runs in results.items():
        row = {"runs": len(runs), **{m: _mean_sd(runs, m) for m in METRICS}}
        for group in GROUPS:
            parts = [r[group] for r in runs if r.get(group)]
            row[group] = {"episodes": parts[0].get("episodes") if parts else 0, **{m: _mean_sd(parts, m) for m in METRICS}}
        summary[variant] = row
    return summary


def settings_lines(settings: dict | None) -> list[str]:
    """What the runs of the table were made with, and what differs between them."""
    if not settings:
        return []
    config, data, differ = settings.get("config", {}), settings.get("dataset"), settings.get("differ") or {}
    made = []
    if data:
        n = data.get("test_episodes")
        size = f" (test split of {n} episode{'' if n == 1 else 's'})" if n is not None else ""
        made.append(f"dataset `{data.get('path')}`{size}")
    if "preset" in config:
        made.append(f"preset {config['preset']}")
    if "steps" in config:
        made.append(f"{config['steps']:,} steps")
    lines = [f"Runs: {', '.join(made)} (every setting: `ablation.json`, `settings`)." if made else "Runs: every setting in `ablation.json`, `settings`."]
    if differ:
        lines += ["", "**The runs pooled here differ in these settings** (run: value):", ""]
        lines += [f"- `{key}`: " + ", ".join(f"{run} {value!r}" for run, value in values.items()) for key, values in differ.items()]
    return lines + [""]


def _paper_cell(mean: float, sd: float) -> str:
    # the paper prints an SD below its 4 decimals as "< 0.0001" (stored as 0.0)
    return f"{mean:.4f} ± {sd:.4f}" if sd else f"{mean:.4f} ± < 0.0001"


def ablation_table(summary: dict) -> str:
    def cell(v):
        if v["mean"] is None:
            return "n/a"
        return f"{v['mean']:.4f} ± {v['sd']:.4f}" if v["sd"] is not None else f"{v['mean']:.4f}"

    order = ("nrmse", "s_cossim", "t_iou", "w_f1", "s_ccc")  # the paper's column order
    lines = [
        *settings_lines(summary.get("settings")),
        "Each cell: mean ± sample SD over the seeds; a cell of one seed shows its value alone.",
        "",
        "| variant | runs | " + " | ".join(LABELS[m] for m in order) + " |",
        "|---|---|" + "---|" * len(order),
    ]
    for variant, name in VARIANTS.items():
        if variant in summary:
            row = summary[variant]
            seeds = row.get("seeds")
            runs = f"{row['runs']} (seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))})" if seeds else row["runs"]
            lines.append(f"| {name} (ours) | {runs} | " + " | ".join(cell(row[m]) for m in order) + " |")
    for group, title in GROUPS.items():
        rows = {v: summary[v][group] for v in VARIANTS if v in summary and group in summary[v]}
        if not any(r["episodes"] for r in rows.values()):
            continue
        lines += ["", f"The same runs on the test split's {title} only:", ""]
        lines.append("| variant | episodes | " + " | ".join(LABELS[m] for m in order) + " |")
        lines.append("|---|---|" + "---|" * len(order))
        for variant, row in rows.items():
            lines.append(f"| {VARIANTS[variant]} (ours) | {row['episodes']} | " + " | ".join(cell(row[m]) for m in order) + " |")
    lines.append("")
    lines.append("The paper's Table S1 (its real data, five runs), for reference:")
    lines.append("")
    lines.append("| variant | " + " | ".join(LABELS[m] for m in order) + " |")
    lines.append("|---|" + "---|" * len(order))
    for variant, name in VARIANTS.items():
        p = PAPER_TABLE[variant]
        lines.append(f"| {name} | " + " | ".join(_paper_cell(*p[m]) for m in order) + " |")
    return "\n".join(lines) + "\n"
