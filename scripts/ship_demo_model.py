"""Copy a trained run into the package as the shipped demo model, with its model card.

    python scripts/ship_demo_model.py --run runs/demo --eval runs/demo/eval_test.json \
        --command "mtnet train --data data/vt --out runs/demo --preset demo"

Writes ``mtnet/assets/demo_model/``: ``model.safetensors`` and
``checkpoint.json`` (what ``Predictor()`` loads), ``metrics_test.json`` (the
evaluation it was shipped with) and ``MODEL_CARD.md``. The card is generated
from the run's own files, so every figure on it is the one measured.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
DEST = REPO / "mtnet" / "assets" / "demo_model"
LIMIT_MB = 20.0


def fmt(v) -> str:
    return "n/a" if v is None else f"{v:.4f}"


def losses_line(ablate: str) -> str:
    from mtnet.losses import ABLATIONS

    if ablate == "none":
        return "all eleven of the paper's, weighted as the preset's (the aligned MTNet), and the touch-map loss."
    off = ", ".join(ABLATIONS[ablate])
    return f"the preset's, with `--ablate {ablate}` (off: {off}; why: docs/model.md), and the touch-map loss."


def card(run: Path, info: dict, result: dict, command: str, data_seed: str, val: dict | None = None) -> str:
    from mtnet.evaluate import LABELS, METRICS, PAPER_ALIGNED

    cfg = info.get("train_config", {})
    model = cfg.get("model", {})
    size_mb = (run / "model.safetensors").stat().st_size / 2**20
    lines = [
        "# Model card: the Mirror Touch demo MTNet",
        "",
        "The model `mtnet predict`, `mtnet eval` and the server use when no `--checkpoint` is given.",
        "",
        "## How it was made",
        "",
        f"- Command: {command if '`' in command else f'`{command}`'}",  # a command given with its own code spans is kept as given
        f"- Data: the default synthetic VT dataset, `mtnet data generate --out data/vt` (data seed {data_seed}); train split only.",
        f"- Preset `{cfg.get('preset')}`, {cfg.get('steps')} steps of {cfg.get('runs_per_batch')} runs x {cfg.get('run_length')} windows, seed {cfg.get('seed')}, "
        f"{info.get('processes', 1)} process(es).",
        f"- Losses: {losses_line(cfg.get('loss', {}).get('ablate', 'none'))}",
        f"- Training time on the development machine (2 CPU cores): {info.get('train_seconds', 0) / 60:.1f} min.",
        f"- Model: K = {model.get('k')} frames of {model.get('image_width')}x{model.get('image_height')}, ResNet channels {model.get('channels')}, blocks per stage {model.get('blocks_per_stage')}, "
        f"latent {model.get('latent_dim')}; weights {size_mb:.1f} MiB (limit {LIMIT_MB:.0f} MB).",
        f"- Hand: `{info.get('hand', {}).get('name', '?')}` (identity `{info.get('hand_identity', '?')[:16]}...`); a checkpoint for another hand is refused.",
        "",
        f"## Test metrics (split `{result.get('split')}`, {result.get('episodes')} episodes)",
        "",
        "| metric | all | seen objects | unseen objects | paper (aligned MTNet) |",
        "| --- | --- | --- | --- | --- |",
    ]
    seen, unseen = result.get("seen_objects") or {}, result.get("unseen_objects") or {}
    for m in METRICS:
        lines.append(f"| {LABELS[m]} | {fmt(result.get(m))} | {fmt(seen.get(m))} | {fmt(unseen.get(m))} | {PAPER_ALIGNED[m]:.4f} |")
    reached = [m for m in ("t_iou", "w_f1", "s_ccc") if (result.get(m) or 0) >= PAPER_ALIGNED[m]]
    missed = [LABELS[m] for m in ("t_iou", "w_f1", "s_ccc") if m not in reached]
    lines += ["", "**Quality goal** (reach or beat the paper's T-IoU, W-F1 and S-CCC): "
              + ("reached." if not missed else f"not reached ({', '.join(missed)} below the paper's).")]
    head = result.get("contact_head") or {}
    if head:
        lines += ["", f"With contact states from the contact head instead of the forces: T-IoU {fmt(head.get('t_iou_head'))}, W-F1 {fmt(head.get('w_f1_head'))}."]
    if val:
        lines += ["", f"Validation split (`mtnet eval --split val`, {val.get('episodes')} episodes): "
                  + ", ".join(f"{LABELS[m]} {fmt(val.get(m))}" for m in METRICS) + "."]
    val_csv = run / "val.csv"
    if val_csv.exists():
        import csv

        rows = list(csv.DictReader(val_csv.open()))
        lines += ["", "Validation split during training (the run's `val.csv`):", "", "| step | S-CCC | T-IoU | W-F1 |", "| --- | --- | --- | --- |"]
        lines += [f"| {r['step']} | {r['s_ccc']} | {r['t_iou']} | {r['w_f1']} |" for r in rows]
    lines += [
        "",
        "The paper's figures are on its real robot data; ours are on synthetic data, so the comparison is a reference, not a like-for-like test. On the default synthetic data even contact states read straight from the true gap between object and pad score below the paper's T-IoU (`scripts/geometric_oracle.py`; docs/model.md, \"When contact is called, and what geometry alone could do\").",
        "",
        "## Limits",
        "",
        "- Trained on synthetic renders of the default robot hand only; on real video expect much worse figures until it is fine-tuned.",
        "- Predicts from the visual prior alone (no touch sensor at inference).",
        "",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", required=True, type=Path)
    p.add_argument("--eval", dest="eval_json", required=True, type=Path, help="the `mtnet eval --json` of this run on the test split")
    p.add_argument("--command", required=True, help="the exact training command, for the card")
    p.add_argument("--data-seed", default="0, the default")
    p.add_argument("--val-eval", type=Path, help="the `mtnet eval --json` of this run on the val split, for a run trained without val")
    args = p.parse_args(argv)
    sys.path.insert(0, str(REPO))
    from mtnet.checkpoint import read_info

    info = read_info(args.run)
    size_mb = (args.run / "model.safetensors").stat().st_size / 1e6
    if size_mb > LIMIT_MB:
        print(f"{args.run}: weights are {size_mb:.1f} MB, over the {LIMIT_MB:.0f} MB limit for the repository", file=sys.stderr)
        return 1
    result = json.loads(args.eval_json.read_text())
    DEST.mkdir(parents=True, exist_ok=True)
    for name in ("model.safetensors", "checkpoint.json"):
        shutil.copy2(args.run / name, DEST / name)
    (DEST / "metrics_test.json").write_text(json.dumps(result, indent=1))
    (DEST / "MODEL_CARD.md").write_text(card(args.run, info, result, args.command, args.data_seed,
                                                  json.loads(args.val_eval.read_text()) if args.val_eval else None))
    print(f"shipped {args.run} -> {DEST} ({size_mb:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
