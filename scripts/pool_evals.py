"""Compare checkpoints over several evaluation sets: `mtnet eval` JSONs pooled per run.

The experiment log (docs/model.md) compares runs over several datasets at once
(every split of seeds 777 and 4242, say). This prints, for each run, the five
metrics averaged over its JSONs with each set weighted by its episode count,
the touches found and the touch-free false alarms summed, a per-set table, and,
where every JSON of a run has it (`mtnet eval` since 2026-12-22), the contact
timing of all its touches found together, so a figure in the log can be
recomputed from the committed JSONs:

    python scripts/pool_evals.py \\
        --run "run 20" docs/experiments/run20/run20_channels24_vt_s*.json \\
        --run "run 19" docs/experiments/run19/run19_steps8000_scenes3000_vt_s*.json \\
        --run "run 13" docs/experiments/run18/run13_vt_s777_*.json \\
              docs/experiments/run18/run13_vt_s4242_val.json docs/experiments/seed4242/run13_*.json

Sets are matched across runs by their `data` directory's name and split, so
every run should be given the same sets (a set one run lacks shows as "-").
A trailing frame size or `_aa` in the name is left out of the match
(`vt_s777_240x180` and `vt_s777_aa` are the set `vt_s777`): `mtnet data
generate --width W --height H` or `--antialias 4` with the same seed renders
the same scenes at another size or anti-aliased, and such runs compare on them.
The weighting is by episodes, not by frames or contact segments: it is the
log's convention, close to but not the same as one evaluation of all the
episodes together.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

from mtnet.evaluate import LABELS, METRICS
from mtnet.metrics import lags_from_histogram, timing_summary

# another rendering of the same scenes: another frame size, or anti-aliased
RENDERING_SUFFIX = re.compile(r"_(\d+x\d+|aa)$")


def set_name(result: dict) -> str:
    name = RENDERING_SUFFIX.sub("", Path(str(result.get("data", "?"))).name)
    return f"{name} {result.get('split', '?')}"


def load(path: Path) -> dict:
    try:
        result = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SystemExit(f"error: {path}: not a readable `mtnet eval` JSON ({e})")
    missing = [k for k in ("episodes", *METRICS) if not isinstance(result.get(k), (int, float))]
    if missing:
        raise SystemExit(f"error: {path}: not an `mtnet eval` JSON (no {', '.join(missing)}); write one with `mtnet eval --json FILE`")
    return result


def pool(results: list[dict]) -> dict:
    """Episode-weighted means of the five metrics; counts of touches and false alarms summed."""
    episodes = sum(r["episodes"] for r in results)
    if episodes == 0:
        raise ValueError("no episodes to pool")
    pooled = {k: sum(r[k] * r["episodes"] for r in results) / episodes for k in METRICS}
    pooled["episodes"] = episodes
    errors = [r.get("contact_errors") or {} for r in results]
    for key in ("segments", "segments_detected", "fp_no_touch"):
        pooled[key] = sum(int(e.get(key, 0)) for e in errors) if all(key in e for e in errors) else None
    return pooled


def pooled_timing(results: list[dict]) -> dict | None:
    """The contact timing of every touch found in ``results`` together (from
    each JSON's lag histograms: exact, not a mean of medians); None unless
    every JSON has one."""
    timings = [r.get("contact_timing") for r in results]
    if not all(t and "touches" in t for t in timings):
        return None
    lags = {}
    for end in ("onset", "offset"):
        parts = [lags_from_histogram(t[end]["histogram"]) for t in timings if t.get(end)]
        lags[end] = [int(v) for part in parts for v in part]
    return timing_summary(lags["onset"], lags["offset"], tolerance=timings[0].get("tolerance_frames", 3))


def timing_table(runs: dict[str, list[dict]]) -> list[str]:
    """Lines of the pooled contact-timing table, for the runs that have it."""
    rows = []
    for name, results in runs.items():
        t = pooled_timing(results)
        if t is None or t["onset"] is None:
            continue
        cells = []
        for end in ("onset", "offset"):
            e = t[end]
            q1, q3 = e["quartiles_frames"]
            cells.append(f"{e['median_frames']:+.1f} ({q1:+.1f} to {q3:+.1f}) | {100 * e['within_tolerance']:.0f} / {100 * e['early']:.0f} / {100 * e['late']:.0f} %")
        rows.append(f"| {name} | {t['touches']:,} | " + " | ".join(cells) + " |")
    if not rows:
        return []
    title = ("Contact timing of the touches found (predicted minus true, frames; median and quartiles; "
             "within / earlier / later than 3 frames):")
    return ["", title, "",
            "| run | touches | onset | onset within / early / late | offset | offset within / early / late |", "|---" * 6 + "|", *rows]


def table(runs: dict[str, list[dict]]) -> str:
    lines = ["| run | episodes | " + " | ".join(LABELS[k] for k in METRICS) + " | touches found | touch-free false alarms |",
             "|---" * (len(METRICS) + 4) + "|"]
    for name, results in runs.items():
        p = pool(results)
        found = "-" if p["segments"] is None else f"{p['segments_detected']:,} / {p['segments']:,}"
        alarms = "-" if p["fp_no_touch"] is None else f"{p['fp_no_touch']:,}"
        lines.append(f"| {name} | {p['episodes']:,} | " + " | ".join(f"{p[k]:.4f}" if k == "nrmse" else f"{p[k]:.3f}" for k in METRICS) + f" | {found} | {alarms} |")
    sets = list(dict.fromkeys(set_name(r) for results in runs.values() for r in results))
    lines += ["", "T-IoU / W-F1 / S-CCC set by set:", "", "| set | " + " | ".join(runs) + " |", "|---" * (len(runs) + 1) + "|"]
    for s in sets:
        cells = []
        for results in runs.values():
            hit = [r for r in results if set_name(r) == s]
            cells.append(" / ".join(f"{hit[0][k]:.3f}" for k in ("t_iou", "w_f1", "s_ccc")) if hit else "-")
        lines.append(f"| {s} | " + " | ".join(cells) + " |")
    lines += timing_table(runs)
    return "\n".join(lines)


def parse(argv: list[str]) -> dict[str, list[Path]]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--run", nargs="+", action="append", required=True, metavar=("NAME", "JSON"),
                        help="a run's name, then its `mtnet eval` JSONs (repeat --run for each run)")
    args = parser.parse_args(argv)
    runs: dict[str, list[Path]] = {}
    for name, *files in args.run:
        if not files:
            parser.error(f"--run {name!r} names no JSON files")
        if name in runs:
            parser.error(f"--run {name!r} is given twice")
        runs[name] = [Path(f) for f in files]
    return runs


def main(argv: list[str] | None = None) -> int:
    runs = parse(sys.argv[1:] if argv is None else argv)
    loaded = {}
    for name, files in runs.items():
        results = [load(f) for f in files]
        names = [set_name(r) for r in results]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise SystemExit(f"error: run {name!r} has more than one JSON of {', '.join(twice)}")
        loaded[name] = results
    print(table(loaded))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
