"""Training, evaluation and the ablation end to end, on a tiny model and dataset."""

import json
import os
import re
import subprocess
import sys

import numpy as np
import pytest
import torch

from mtnet.ablate import ablation_table, summarise
from mtnet.checkpoint import load_checkpoint, read_info
from mtnet.data import format as fmt
from mtnet.evaluate import METRICS, evaluate, markdown_table
from mtnet.losses import LOSS_NAMES
from mtnet.metrics import sensor_contact
from mtnet.models.mtnet import MTNetConfig
from mtnet.train import TrainConfig, train

TINY = {"steps": 6, "runs_per_batch": 2, "run_length": 4, "warmup_steps": 2, "log_every": 2, "checkpoint_every": 3, "threads": 1,
        "model": {"channels": [4, 8], "blocks_per_stage": 1, "feature_dim": 16, "latent_dim": 8, "tactile_hidden": [8, 16], "decoder_hidden": 16, "contrast_dim": 8}}


def tiny_config(**over) -> TrainConfig:
    d = json.loads(json.dumps(TINY))
    d.update(over)
    cfg = TrainConfig.from_dict({**TrainConfig().to_dict(), **{k: v for k, v in d.items() if k != "model"}, "model": {**MTNetConfig().to_dict(), **d["model"]}})
    return cfg


class Killed(Exception):
    """Stands for a kill: raised in place of a training step."""


def train_killed(data, run, cfg, after: int, **kw) -> None:
    """Train ``cfg`` into ``run`` but die before step ``after + 1``, as a kill
    would: a resumed run keeps its settings, so a run cannot be cut short by
    training it for fewer steps."""
    import mtnet.train as mt

    real, calls = mt.optimiser_step, []

    def step(*a, **k):
        if len(calls) == after:
            raise Killed
        calls.append(1)
        return real(*a, **k)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(mt, "optimiser_step", step)
        with pytest.raises(Killed):
            train(data, run, cfg, progress=False, **kw)


@pytest.fixture(scope="module")
def tiny_run(small_dataset, tmp_path_factory):
    torch.set_num_threads(1)
    run = tmp_path_factory.mktemp("runs") / "tiny"
    train(small_dataset, run, tiny_config(), progress=False)
    return run


def test_training_writes_a_complete_run(tiny_run):
    for name in ("model.safetensors", "checkpoint.json", "train_config.json", "losses.csv", "loss_curves.png", "state.pt", "state.json"):
        assert (tiny_run / name).exists(), name
    rows = (tiny_run / "losses.csv").read_text().strip().splitlines()
    header = rows[0].split(",")
    assert all(n in header for n in LOSS_NAMES) and len(rows) == 1 + 6
    last = dict(zip(header, rows[-1].split(",")))
    assert all(last[n] != "" for n in LOSS_NAMES)  # all eleven logged
    assert list((tiny_run / "tensorboard").glob("events.*"))
    # TensorBoard has each step's learning rate beside its losses, as losses.csv does
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(tiny_run / "tensorboard"))
    events.Reload()
    lr = [(int(r.split(",")[0]), float(r.split(",")[1])) for r in rows[1:]]
    assert [e.step for e in events.Scalars("lr")] == [e.step for e in events.Scalars("loss/total")] == [s for s, _ in lr]
    assert [e.value for e in events.Scalars("lr")] == pytest.approx([v for _, v in lr], rel=1e-6)  # float32 in the events
    info = read_info(tiny_run)
    from mtnet.hand.description import HandDescription

    assert info["step"] == 6 and info["hand_identity"] == HandDescription.from_dict(info["hand"]).identity()


def test_resume_continues_from_the_last_checkpoint(small_dataset, tiny_run, tmp_path):
    run = tmp_path / "resumed"
    train_killed(small_dataset, run, tiny_config(), after=3)
    train(small_dataset, run, tiny_config(), resume=True, progress=False)
    rows = (run / "losses.csv").read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == [1, 2, 3, 4, 5, 6]
    assert read_info(run)["step"] == 6
    # and it is the run never interrupted, step for step
    strip = lambda rows: [",".join(r.split(",")[:2] + r.split(",")[3:]) for r in rows]  # noqa: E731 (drop wall time)
    assert strip(rows[1:]) == strip((tiny_run / "losses.csv").read_text().strip().splitlines()[1:])


def test_a_run_resumed_after_a_validation_is_the_run_never_interrupted(small_dataset, tmp_path):
    """The validation at a checkpoint (step 3) draws from torch's generator (it
    builds a model to load the checkpoint); the resume state is saved after it,
    so a run killed after that checkpoint resumes to the uninterrupted steps."""
    strip = lambda run: [",".join(r.split(",")[:2] + r.split(",")[3:]) for r in (run / "losses.csv").read_text().strip().splitlines()[1:]]  # noqa: E731
    whole = tmp_path / "whole"
    train(small_dataset, whole, tiny_config(val_every=3), progress=False)
    assert [int(r.split(",")[0]) for r in (whole / "val.csv").read_text().strip().splitlines()[1:]] == [3, 6]
    resumed = tmp_path / "resumed"
    train_killed(small_dataset, resumed, tiny_config(val_every=3), after=3)
    train(small_dataset, resumed, tiny_config(val_every=3), resume=True, progress=False)
    assert strip(resumed) == strip(whole)


def test_resume_after_a_kill_logs_each_step_once(small_dataset, tmp_path):
    # a run killed between checkpoints has logged steps its checkpoint (step 3)
    # does not hold; the resumed run logs steps 4-6 again, once each
    run = tmp_path / "killed"
    train_killed(small_dataset, run, tiny_config(), after=5)
    log = run / "losses.csv"
    before = log.read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in before[1:]] == [1, 2, 3, 4]  # 4 logged, 5 not yet
    train(small_dataset, run, tiny_config(), resume=True, progress=False)
    rows = log.read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == [1, 2, 3, 4, 5, 6]
    assert rows[:4] == before[:4]  # the checkpointed steps are kept as they were
    seconds = [float(r.split(",")[2]) for r in rows[1:]]
    assert seconds == sorted(seconds) and seconds[3] >= seconds[2]  # the clock goes on


def test_same_seed_same_run(small_dataset, tiny_run, tmp_path):
    train(small_dataset, tmp_path / "again", tiny_config(), progress=False)
    a = (tiny_run / "losses.csv").read_text().splitlines()[1:]
    b = (tmp_path / "again" / "losses.csv").read_text().splitlines()[1:]
    strip = lambda rows: [",".join(r.split(",")[:2] + r.split(",")[3:]) for r in rows]  # noqa: E731 (drop wall time)
    assert strip(a) == strip(b)


def test_a_run_with_the_average_saves_it_and_trains_the_same_weights(small_dataset, tiny_run, tmp_path):
    from safetensors.torch import load_file

    run = tmp_path / "averaged"
    train(small_dataset, run, tiny_config(weight_average=0.9), progress=False)
    raw, plain, averaged = load_file(str(run / "raw" / "model.safetensors")), load_file(str(tiny_run / "model.safetensors")), load_file(str(run / "model.safetensors"))
    # averaging only watches: the raw weights are those of the same run without it
    assert raw.keys() == plain.keys() and all(torch.equal(raw[k], plain[k]) for k in raw)
    assert any(not torch.equal(averaged[k], raw[k]) for k in raw if raw[k].is_floating_point())
    assert read_info(run)["weights"].startswith("average") and read_info(run / "raw")["weights"].startswith("the last step")
    load_checkpoint(run)  # the average is a loadable checkpoint like any other

    # resuming restores the average: 3 steps then 3 more give the 6 steps' average
    resumed = tmp_path / "resumed"
    train_killed(small_dataset, resumed, tiny_config(weight_average=0.9), after=3)
    train(small_dataset, resumed, tiny_config(weight_average=0.9), resume=True, progress=False)
    again = load_file(str(resumed / "model.safetensors"))
    assert all(torch.allclose(again[k].float(), averaged[k].float(), atol=1e-6) for k in averaged)


def test_resuming_an_unaveraged_run_with_an_average_is_refused(small_dataset, tmp_path):
    run = tmp_path / "plain"
    train(small_dataset, run, tiny_config(steps=3), progress=False)
    with pytest.raises(ValueError, match=r"keeps the settings.*weight_average: saved 0.0, given 0.9"):
        train(small_dataset, run, tiny_config(steps=3, weight_average=0.9), resume=True, progress=False)


def test_resuming_an_averaged_run_without_its_average_is_refused(small_dataset, tmp_path):
    run = tmp_path / "averaged"
    train(small_dataset, run, tiny_config(steps=3, weight_average=0.9), progress=False)
    stored = (run / "model.safetensors", run / "raw" / "model.safetensors", run / "state.pt")
    saved = [p.read_bytes() for p in stored]
    with pytest.raises(ValueError, match=r"keeps the settings.*weight_average: saved 0.9, given 0.0"):
        train(small_dataset, run, tiny_config(steps=3), resume=True, progress=False)
    # refused before a step: the average, raw/ and the state are as they were
    assert saved == [p.read_bytes() for p in stored]


def test_unaligned_logs_only_reconstruction(small_dataset, tmp_path):
    cfg = tiny_config(steps=2)
    cfg.loss.ablate = "unaligned"
    train(small_dataset, tmp_path / "u", cfg, progress=False)
    rows = (tmp_path / "u" / "losses.csv").read_text().strip().splitlines()
    row = dict(zip(rows[0].split(","), rows[-1].split(",")))
    assert all(row[n] != "" for n in LOSS_NAMES[:5]) and all(row[n] == "" for n in LOSS_NAMES[5:])


def test_evaluate_reports_the_five_metrics(small_dataset, tiny_run, tmp_path):
    result = evaluate(tiny_run, small_dataset, split="train", figures=tmp_path / "fig", progress=False)
    for m in METRICS:
        assert m in result and m in result["overall"]
    assert set(result["per_sensor"]) == set(json.loads((small_dataset / "dataset.json").read_text())["hand"]["sensor_names"])
    assert result["figures"] and all(os.path.exists(p) for p in result["figures"])
    err = result["contact_errors"]
    assert err["segments"] > 0 and 0 <= err["segments_detected"] <= err["segments"]
    hand = fmt.load_hand(small_dataset)
    true_contact_frames = 0
    for e in fmt.read_manifest(small_dataset)["episodes"]:
        if e["split"] == "train":
            forces = fmt.read_episode(small_dataset / e["file"], fmt.hand_sizes(hand)).forces[4:]
            true_contact_frames += int(sensor_contact(forces, hand.taxel_sensor, 0.05, hand.n_sensors).sum())
    assert err["tp_frames"] + err["fn_frames"] == true_contact_frames
    # synthetic episodes record their events, so each no-touch false alarm gets its cause
    assert sum(err[k] for k in ("fa_near_miss", "fa_touch_approach", "fa_distractor", "fa_other")) == err["fp_no_touch"]
    # correcting one kind of error only removes wrong sensor-frames, so T-IoU cannot fall
    budget = result["error_budget"]
    assert {"without_fn", "without_fp_no_touch", "without_fa_other"} <= set(budget)
    assert all(r["t_iou"] >= budget["as_is"]["t_iou"] - 1e-12 for r in budget.values())
    # one map-shape row per true-contact sensor-frame
    assert result["map_shape"]["sensor_frames"] == true_contact_frames and result["map_shape"]["true_spread"] >= 1.0
    table = markdown_table(result)
    assert "T-IoU" in table and "paper" in table and "Touches found" in table and "What the scene held" in table and "Error budget" in table
    assert "Predicted maps where there is contact" in table
    # a timing for each touch found, and no other
    timing = result["contact_timing"]
    assert timing["touches"] == err["segments_detected"]
    if timing["touches"]:
        assert 0.0 <= timing["onset"]["within_tolerance"] <= 1.0 and "Timing of the" in table
        on = timing["onset"]
        assert on["early"] + on["late"] + on["within_tolerance"] == pytest.approx(1.0)


def test_an_evaluation_of_shared_predictions_is_the_evaluation(small_dataset, tiny_run):
    """What a validation under torchrun does: each process predicts its share
    of a split, one scores them all; the result is the single-process one."""
    from mtnet.evaluate import predict_split

    shares = [predict_split(tiny_run, small_dataset, "train", share=(r, 2)) for r in (0, 1)]
    assert sorted(shares[0]) == [0, 3] and sorted(shares[1]) == [2, 5]  # every other train episode
    assert evaluate(tiny_run, small_dataset, split="train", progress=False, predictions={**shares[0], **shares[1]}) == \
        evaluate(tiny_run, small_dataset, split="train", progress=False)
    with pytest.raises(ValueError, match=r"no prediction given for episode 2 of split 'train'"):
        evaluate(tiny_run, small_dataset, split="train", progress=False, predictions=shares[0])


def test_checkpoint_predicts_like_the_trained_model(tiny_run, small_dataset):
    model, info = load_checkpoint(tiny_run)
    x = torch.randint(0, 255, (2, 5, 3, 120, 160), dtype=torch.uint8)
    f1, c1 = model.predict(x)
    model2, _ = load_checkpoint(tiny_run / "model.safetensors")
    f2, c2 = model2.predict(x)
    assert torch.equal(f1, f2) and torch.equal(c1, c2)
    assert np.isfinite(f1.numpy()).all()


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "mtnet.cli", *args], capture_output=True, text=True, env={**os.environ, "PYTHONPATH": os.getcwd()})


def test_ablation_table_over_seeds(small_dataset, tmp_path):
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({**TINY, "steps": 2, "checkpoint_every": 2}))
    res = run_cli("ablate", "--data", str(small_dataset), "--out", str(tmp_path / "abl"), "--seeds", "2", "--steps", "2",
                  "--variant", "unaligned", "--variant", "none", "--config", str(config), "--quiet")
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "abl" / "ablation.json").read_text())
    assert set(summary) == {"unaligned", "none", "settings"} and summary["none"]["runs"] == 2
    table = (tmp_path / "abl" / "ablation.md").read_text()
    assert "Aligned MTNet (ours)" in table and "±" in table and "0.8814" in table  # ours beside the paper's
    assert (tmp_path / "abl" / "none" / "seed_1" / "eval_test.json").exists()
    assert len(summary["none"]["t_iou"]["values"]) == 2 and "unseen_objects" in summary["none"]
    assert (tmp_path / "abl" / "ablation.png").stat().st_size > 10_000
    # one (variant, seed) per process, then one table of every finished run
    res = run_cli("ablate", "--data", str(small_dataset), "--out", str(tmp_path / "abl"), "--seed", "3", "--steps", "2",
                  "--variant", "unaligned", "--config", str(config), "--quiet")
    assert res.returncode == 0, res.stderr
    assert json.loads((tmp_path / "abl" / "ablation.json").read_text())["unaligned"]["seeds"] == [0, 1, 3]  # every finished run
    res = run_cli("ablate", "--out", str(tmp_path / "abl"), "--report")
    assert res.returncode == 0, res.stderr
    summary = json.loads((tmp_path / "abl" / "ablation.json").read_text())
    assert summary["unaligned"]["seeds"] == [0, 1, 3] and summary["none"]["seeds"] == [0, 1]
    assert len(summary["unaligned"]["t_iou"]["values"]) == 3 and "| 3 (seeds 0, 1, 3) |" in res.stdout
    res = run_cli("ablate", "--out", str(tmp_path / "empty"), "--report")
    assert res.returncode == 1 and "no finished ablation run" in res.stderr and "Traceback" not in res.stderr
    res = run_cli("ablate", "--out", str(tmp_path / "abl"))
    assert res.returncode == 2 and "--data is required" in res.stderr


def test_ablation_summary_by_hand():
    run = lambda t, u: {"t_iou": t, "w_f1": 0.5, "nrmse": None, "s_cossim": 0.1, "s_ccc": 0.2,
                        "unseen_objects": {"episodes": 3, "t_iou": u, "w_f1": 0.4, "nrmse": 0.01, "s_cossim": 0.1, "s_ccc": 0.2},
                        "seen_objects": {"episodes": 0, **{m: None for m in METRICS}}}
    summary = summarise({"none": [run(0.2, 0.1), run(0.4, 0.3)], "unaligned": [run(0.1, 0.0)]})
    assert summary["none"]["t_iou"]["mean"] == pytest.approx(0.3) and summary["none"]["t_iou"]["sd"] == pytest.approx(0.1414213562)
    assert summary["none"]["t_iou"]["values"] == [0.2, 0.4] and summary["none"]["nrmse"]["mean"] is None
    assert summary["unaligned"]["t_iou"]["sd"] is None  # one seed: no SD, not a zero one
    assert summary["none"]["unseen_objects"]["t_iou"]["mean"] == pytest.approx(0.2)
    table = ablation_table(summary)
    assert "split's unseen objects only" in table and "split's seen objects only" not in table  # no seen-object episodes: no table
    assert "| Aligned MTNet (ours) | 2 | n/a | 0.1000 ± 0.0000 | 0.3000 ± 0.1414 |" in table


def test_cli_train_eval_and_ablate(small_dataset, tmp_path):
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({**TINY, "steps": 2, "checkpoint_every": 2}))
    run = tmp_path / "cli_run"
    res = run_cli("train", "--data", str(small_dataset), "--out", str(run), "--config", str(config), "--quiet")
    assert res.returncode == 0, res.stderr
    out = tmp_path / "eval.json"
    res = run_cli("eval", "--checkpoint", str(run), "--data", str(small_dataset), "--split", "train", "--json", str(out), "--quiet")
    assert res.returncode == 0, res.stderr
    result = json.loads(out.read_text())
    assert all(m in result for m in METRICS)
    res = run_cli("eval", "--checkpoint", str(tmp_path), "--data", str(small_dataset), "--quiet")
    assert res.returncode == 1 and "checkpoint.json" in res.stderr and "Traceback" not in res.stderr


# mtnet train, recording (not changing) what each rank does: the loss total
# of each of its steps, and how many episodes it predicts (the validation's)
SPY_SCRIPT = """
import json, os, sys
import mtnet.predict as mp
import mtnet.train as mt
from mtnet.cli import main
seen, real_step, real_predict = {"totals": [], "predicted": 0}, mt.optimiser_step, mp.Predictor.predict_video
def note():
    with open(os.path.join(sys.argv[1], "rank%s.json" % os.environ["RANK"]), "w") as fh:
        json.dump(seen, fh)
def step(*a, **k):
    terms = real_step(*a, **k)
    seen["totals"].append(float(terms["total"].detach()))
    note()
    return terms
def predict_video(*a, **k):
    seen["predicted"] += 1
    note()
    return real_predict(*a, **k)
mt.optimiser_step, mp.Predictor.predict_video = step, predict_video
try:
    main(sys.argv[2:])
finally:  # the native threads left when mtnet train is done, just before Python exits
    tasks = "/proc/self/task"
    seen["threads"] = sorted(open(os.path.join(tasks, t, "comm")).read().strip() for t in os.listdir(tasks)) if os.path.isdir(tasks) else None
    note()
"""


def test_torchrun_two_processes_train_one_model(small_dataset, tmp_path):
    """``torchrun`` with 2 processes (DDP over gloo): both ranks step together,
    end with the same weights, and rank 0 alone writes the run and says where;
    the losses it logs are the mean of both ranks', not its own. Both ranks
    predict a share of the val episodes (neither waits at a collective for a
    whole validation) and rank 0 scores them: the figures one process scores
    from the same checkpoint. DDP looks for unused parameters only where there
    are some (else it warns): none in this config, the contact head in one
    whose contact BCE has weight 0. Each rank frees the process
    group before Python exits: no gloo worker thread is left running."""
    import csv
    import shutil

    data = tmp_path / "data"
    shutil.copytree(small_dataset, data)
    manifest = json.loads((data / fmt.MANIFEST).read_text())
    for e in manifest["episodes"]:
        if e["id"] in (4, 5):  # three val episodes (1, 4, 5), two of them touched: rank 0 predicts 1 and 5, rank 1 episode 4
            e["split"] = "val"
    for s in manifest["hand_sequences"]:  # a sequence is in its episode's split
        s["split"] = next(e["split"] for e in manifest["episodes"] if e["id"] == s["episode"])
    (data / fmt.MANIFEST).write_text(json.dumps(manifest))
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({**TINY, "steps": 3, "checkpoint_every": 3, "val_every": 3}))
    run = tmp_path / "ddp_run"
    script = tmp_path / "spy_train.py"
    script.write_text(SPY_SCRIPT)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", str(script), str(tmp_path),
         "train", "--data", str(data), "--out", str(run), "--config", str(config), "--quiet"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    assert res.stdout.count(f"checkpoint and logs in {run}") == 1, res.stdout  # once, not once per rank
    assert "find_unused_parameters" not in res.stderr, res.stderr[-3000:]
    replicas = json.loads((run / "replicas.json").read_text())
    assert replicas["processes"] == 2 and len(replicas["digests"]) == 2
    assert replicas["digests"][0] == replicas["digests"][1]
    assert read_info(run)["processes"] == 2
    rows = (run / "losses.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + 3  # header and one row per step, written once (by rank 0)
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text())["totals"] for r in (0, 1)]
    assert ranks[0] != ranks[1]  # each rank's own batches
    logged = [float(r.split(",")[rows[0].split(",").index("total")]) for r in rows[1:]]
    assert logged == pytest.approx([(a + b) / 2 for a, b in zip(*ranks)], rel=1e-6)
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text())["predicted"] for r in (0, 1)]
    assert ranks == [2, 1]  # each val episode predicted once, by one rank
    # the process group is freed before Python exits, its gloo worker threads joined: one
    # left running could still be releasing a collective's tensors (which takes the GIL) as
    # the interpreter finalizes, and Python ends such a thread with a C++ std::terminate
    # (Distributed.close); threads named where /proc tells them (Linux)
    for r in (0, 1):
        threads = json.loads((tmp_path / f"rank{r}.json").read_text())["threads"]
        assert threads is None or not [t for t in threads if "gloo" in t], f"rank {r} ends with the process group's threads running: {threads}"
    torch.set_num_threads(1)  # as each rank predicted
    alone = evaluate(run, data, split="val", progress=False)
    alone = {**alone, **alone["contact_head"]}
    with open(run / "val.csv", newline="") as fh:
        validated = list(csv.DictReader(fh))
    assert validated == [{"step": "3", **{k: "" if alone[k] is None else f"{alone[k]:.5f}" for k in ("nrmse", "s_cossim", "s_ccc",
                                                                                                     "t_iou", "w_f1", "t_iou_head", "w_f1_head")}}]
    assert validated[0]["nrmse"] and validated[0]["s_ccc"]  # scored: the touched episodes are in
    # a config that leaves parameters unused trains too (DDP told of them): a loss weight of 0, which only
    # the pass over the first batch finds (the unaligned variant's, the rule knows: the test above)
    no_bce = tmp_path / "no_bce.json"
    no_bce.write_text(json.dumps({**TINY, "steps": 2, "checkpoint_every": 2, "val_every": 0, "loss": {"weights": {"bce_contact": 0.0}}}))
    unused = tmp_path / "ddp_unused"
    res = subprocess.run(
        [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", "-m", "mtnet", "train", "--data",
         str(data), "--out", str(unused), "--config", str(no_bce), "--quiet"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]  # "Expected to have finished reduction in the prior iteration" at step 2
    assert len(set(json.loads((unused / "replicas.json").read_text())["digests"])) == 1


@pytest.mark.parametrize("ablate", ["none", "unaligned", "no_distribution", "no_representational", "no_relational"])
def test_the_parameters_a_loss_pass_leaves_unused_are_known(small_dataset, ablate):
    """What DDP is told (find_unused_parameters) is what a pass leaves without a
    gradient: told wrongly that none are, DDP fails at the second step; told
    that some are where none are, it warns and walks the graph each step."""
    import mtnet.train as mt
    from mtnet.data.windows import WindowDataset

    cfg = tiny_config()
    cfg.loss.ablate = ablate
    ds = WindowDataset(small_dataset, split="train", k=cfg.model.k, touch_maps=True, touch_cell=cfg.model.touch_map_stride)
    torch.manual_seed(0)
    model = mt.MTNet(ds.hand, cfg.model)
    loss_pass = mt.LossPass(model, cfg.loss)
    batch = mt.RunSampler(ds, cfg.run_length, cfg.contact_run_fraction, 0).draw(2)
    loss_pass(batch)["total"].backward()
    unused = {n for n, p in model.named_parameters() if p.requires_grad and p.grad is None}
    assert set(loss_pass.unused_parameters()) == unused
    assert bool(unused) == (ablate in ("unaligned", "no_representational"))
    assert set(loss_pass.unused_parameters(batch)) == unused  # a real pass finds no more


def test_a_real_pass_finds_what_a_loss_weight_of_0_leaves_unused_and_changes_nothing(small_dataset):
    """A contact BCE of weight 0 leaves the contact head without a gradient, which the rule does not
    know of: DDP, told of none, failed at the second step. A pass over the first batch finds it; the
    pass leaves torch's random state, the gradients and the sampler as they were."""
    import mtnet.train as mt
    from mtnet.data.windows import WindowDataset

    cfg = tiny_config()
    cfg.loss.weights["bce_contact"] = 0.0
    ds = WindowDataset(small_dataset, split="train", k=cfg.model.k, touch_maps=True, touch_cell=cfg.model.touch_map_stride)
    torch.manual_seed(0)
    model = mt.MTNet(ds.hand, cfg.model)
    loss_pass = mt.LossPass(model, cfg.loss)
    sampler = mt.RunSampler(ds, cfg.run_length, cfg.contact_run_fraction, 0)
    assert loss_pass.unused_parameters() == []
    rng, drawn = torch.get_rng_state(), sampler.rng.bit_generator.state
    first = sampler.peek(2)
    unused = loss_pass.unused_parameters(first)
    assert unused and {n.split(".")[0] for n in unused} == {"contact_head"}
    assert torch.equal(torch.get_rng_state(), rng) and sampler.rng.bit_generator.state == drawn
    assert all(p.grad is None for p in model.parameters())
    batch = sampler.draw(2)  # the peeked batch is the first one drawn
    assert set(batch) == set(first) and all(torch.equal(batch[k], first[k]) for k in batch)


def test_a_run_with_the_proximity_head_trains_and_diagnoses(small_dataset, tmp_path):
    from mtnet.diagnose import diagnose_paths, paths_table

    torch.set_num_threads(1)
    cfg = tiny_config()
    cfg.model.proximity_head = True
    cfg.loss.weights["proximity"] = 1.0
    run = train(small_dataset, tmp_path / "prox", cfg, progress=False)
    rows = (run / "losses.csv").read_text().strip().splitlines()
    last = dict(zip(rows[0].split(","), rows[-1].split(",")))
    assert float(last["proximity"]) > 0
    assert load_checkpoint(run)[0].proximity_head is not None
    result = diagnose_paths(run, small_dataset, split="train", episodes=2, progress=False)
    prox = result["proximity"]
    assert 0.0 <= prox["mae"] <= 1.0 and (prox["auroc"] is None or 0.0 <= prox["auroc"] <= 1.0)
    assert "Closeness of the last frame" in paths_table(result)


def test_a_run_with_touch_maps_at_stride_4_trains_and_predicts(small_dataset, tmp_path):
    """``touch_map_stride`` 4 reaches the dataset (maps of 4-pixel cells) and
    the loss, also with the augmentation's shift (4 pixels a cell), and its
    checkpoint predicts with the same encoder."""
    from mtnet.predict import Predictor

    torch.set_num_threads(1)
    cfg = tiny_config(steps=2, log_every=1, checkpoint_every=2, augment={"on": True, "shift_probability": 1.0})
    cfg.model.channels, cfg.model.touch_map_stride = (4, 8, 8), 4
    run = train(small_dataset, tmp_path / "ts4", cfg, progress=False)
    rows = (run / "losses.csv").read_text().strip().splitlines()
    last = dict(zip(rows[0].split(","), rows[-1].split(",")))
    assert np.isfinite(float(last["touch_map"])) and float(last["touch_map"]) > 0
    model = load_checkpoint(run)[0]
    assert model.config.touch_map_stride == 4 and model.frame_encoder.lateral is not None
    ep = fmt.read_episode(small_dataset / fmt.read_manifest(small_dataset)["episodes"][0]["file"], fmt.hand_sizes(fmt.load_hand(small_dataset)))
    pred = Predictor(run, hand=fmt.load_hand(small_dataset)).predict_video(ep.frames[:8])
    assert pred.forces.shape[0] == 8 - cfg.model.k + 1 and np.isfinite(pred.forces).all()


def test_hard_negatives_reach_the_training_loop_without_a_proximity_head(small_dataset, tmp_path):
    torch.set_num_threads(1)
    runs = {}
    for name, strength, start in (("plain", 0.0, 0), ("hard", 4.0, 0), ("late", 4.0, 1)):
        cfg = tiny_config(steps=2, log_every=1, checkpoint_every=2, hard_negative_from=start)
        cfg.loss.hard_negative_weight = strength
        run = train(small_dataset, tmp_path / name, cfg, progress=False)
        rows = (run / "losses.csv").read_text().strip().splitlines()
        runs[name] = [dict(zip(rows[0].split(","), row.split(","))) for row in rows[1:3]]  # steps 1 and 2
    assert json.loads((tmp_path / "hard" / "checkpoint.json").read_text())["train_config"]["loss"]["hard_negative_weight"] == 4.0
    plain, hard, late = runs["plain"], runs["hard"], runs["late"]
    # step 1: the same weights and batch, so only the touch decisions' terms move
    assert hard[0]["wmse_visual"] == plain[0]["wmse_visual"]
    assert hard[0]["bce_contact"] != plain[0]["bce_contact"] and hard[0]["touch_map"] != plain[0]["touch_map"]
    # switched on from step index 1: step 1 is the plain run's, step 2 is weighted
    assert {k: v for k, v in late[0].items() if k != "seconds"} == {k: v for k, v in plain[0].items() if k != "seconds"}
    assert late[1]["wmse_visual"] == plain[1]["wmse_visual"] and late[1]["bce_contact"] != plain[1]["bce_contact"]


def test_diagnose_scores_each_decode_path(small_dataset, tiny_run, tmp_path):
    from mtnet.diagnose import PATHS, diagnose_paths, paths_table

    result = diagnose_paths(tiny_run, small_dataset, split="train", episodes=None, progress=False)
    assert set(result["paths"]) == set(PATHS) and result["episodes"] == 4
    # the inference path is exactly what `mtnet eval` scores
    evaluated = evaluate(tiny_run, small_dataset, split="train", progress=False)
    reference = evaluated["overall"]
    for m in ("nrmse", "s_cossim", "t_iou"):
        assert result["paths"]["prior_mean"][m] == pytest.approx(reference[m], abs=1e-6)
    # the tactile path sees the true forces: its error differs from the prior's
    assert result["paths"]["tactile_mean"]["nrmse"] != pytest.approx(reference["nrmse"], abs=1e-9)
    assert result["latent"]["dims"] == 8 and 0 <= result["latent"]["dims_used_by_q_t"] <= 8
    ev = result["touch_evidence"]
    assert ev["auroc"] is None or 0.0 <= ev["auroc"] <= 1.0
    assert [r["logit"] for r in ev["thresholds"]] == [-1.0, 0.0, 1.0, 2.0] and all(0.0 <= r["t_iou"] <= 1.0 for r in ev["thresholds"])
    assert ev["auroc_touch_vs_near"] is None or 0.0 <= ev["auroc_touch_vs_near"] <= 1.0
    assert ev["near_sensor_frames"] > 0  # generated episodes bring objects within reach without touching
    assert result["proximity"] is None  # no proximity head
    assert "mean of q_t" in paths_table(result) and "Touch evidence" in paths_table(result)
    # the inference path's contact timing is the one `mtnet eval` reports
    assert result["paths"]["prior_mean"]["timing"] == evaluated["contact_timing"]
    # every path and threshold times the touches it finds, at most every true touch
    segments = evaluated["contact_errors"]["segments"]
    assert all(0 <= r["timing"]["touches"] <= segments for r in (*result["paths"].values(), *ev["thresholds"]))
    assert "Contact timing" in paths_table(result)
    from mtnet.diagnose import timing_line
    from mtnet.metrics import timing_summary

    made = {"paths": {"prior_mean": {"timing": timing_summary([-2, -1], [4, 6])}}, "touch_evidence": {"thresholds": [{"logit": 1.0, "timing": timing_summary([], [])}]}}
    assert "prior mean -1.5 / +5.0 over 2 touches" in timing_line(made) and "touch evidence > 1 no touch found" in timing_line(made)
    res = run_cli("diagnose", "--checkpoint", str(tiny_run), "--data", str(small_dataset), "--split", "train", "--episodes", "1", "--json", str(tmp_path / "d.json"), "--quiet")
    assert res.returncode == 0, res.stderr
    assert json.loads((tmp_path / "d.json").read_text())["episodes"] == 1


def test_a_finished_run_is_not_overwritten_without_resume_or_force(small_dataset, tmp_path):
    run = tmp_path / "kept"
    train(small_dataset, run, tiny_config(steps=3), progress=False)
    weights = (run / "model.safetensors").read_bytes()
    (run / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match=r"already holds a training run at step 3 .*--resume.*--force"):
        train(small_dataset, run, tiny_config(steps=2), progress=False)
    assert (run / "model.safetensors").read_bytes() == weights and read_info(run)["step"] == 3
    # the CLI says so in one line, and refuses --resume with --force
    res = run_cli("train", "--data", str(small_dataset), "--out", str(run), "--steps", "2", "--quiet")
    assert res.returncode != 0 and "already holds a training run" in res.stderr and "Traceback" not in res.stderr
    res = run_cli("train", "--data", str(small_dataset), "--out", str(run), "--resume", "--force", "--quiet")
    assert res.returncode == 2 and "give one of them" in res.stderr
    # --force starts over: a new log from step 1, the user's own files left alone
    train(small_dataset, run, tiny_config(steps=2), progress=False, force=True)
    rows = (run / "losses.csv").read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in rows[1:]] == [1, 2] and read_info(run)["step"] == 2
    assert (run / "notes.txt").read_text() == "mine"


def test_a_dataset_given_as_out_is_refused_with_force_too(small_dataset):
    """--data and --out swapped wrote the run's checkpoint, log and state among the episodes."""
    before = sorted(p.name for p in small_dataset.iterdir())
    for force in (False, True):
        with pytest.raises(ValueError, match=r"is a dataset \(it holds dataset.json\); give --out a directory of the run's own"):
            train(small_dataset, small_dataset, tiny_config(steps=1), progress=False, force=force)
    assert sorted(p.name for p in small_dataset.iterdir()) == before


# ------------------------------------------------------------------ resume keeps the run's settings and hand
def test_resume_with_other_settings_is_refused_naming_the_keys(small_dataset, tmp_path):
    run = tmp_path / "finished"
    train(small_dataset, run, tiny_config(steps=3), progress=False)
    saved = (run / "train_config.json").read_text(), (run / "checkpoint.json").read_text(), (run / "state.pt").read_bytes()
    # a plain --resume passes the preset's steps; --ablate switches losses off mid-run
    with pytest.raises(ValueError, match=r"keeps the settings.*steps: saved 3, given 6.*same --config.*--force or another --out"):
        train(small_dataset, run, tiny_config(steps=6), resume=True, progress=False)
    cfg = tiny_config(steps=3)
    cfg.loss.ablate = "no_distribution"
    with pytest.raises(ValueError, match=r"loss.ablate: saved 'none', given 'no_distribution'"):
        train(small_dataset, run, cfg, resume=True, progress=False)
    assert saved == ((run / "train_config.json").read_text(), (run / "checkpoint.json").read_text(), (run / "state.pt").read_bytes())
    train(small_dataset, run, tiny_config(steps=3), resume=True, progress=False)  # the same settings: nothing left to do
    assert read_info(run)["step"] == 3


def test_resume_of_a_checkpoint_without_its_training_state_is_refused(small_dataset, tmp_path):
    """A run copied without state.pt (the largest file): --resume started it over from step 0,
    without a word, and wrote over the finished weights and their log."""
    run = tmp_path / "copied"
    train(small_dataset, run, tiny_config(steps=3), progress=False)
    (run / "state.pt").unlink()
    kept = {n: (run / n).read_bytes() for n in ("model.safetensors", "checkpoint.json", "losses.csv")}
    with pytest.raises(ValueError, match=r"holds a checkpoint at step 3 but not its training state, state.pt .*copy state.pt back.*--force"):
        train(small_dataset, run, tiny_config(steps=3), resume=True, progress=False)
    assert kept == {n: (run / n).read_bytes() for n in kept}
    res = run_cli("train", "--data", str(small_dataset), "--out", str(run), "--resume", "--steps", "3", "--quiet")
    assert res.returncode != 0 and "not its training state" in res.stderr and "Traceback" not in res.stderr


def test_resume_on_a_dataset_of_another_hand_is_refused(small_dataset, tmp_path):
    run = tmp_path / "other_hand"
    train(small_dataset, run, tiny_config(steps=3), progress=False)
    info = json.loads((run / "checkpoint.json").read_text())
    info["hand_identity"], info["hand"]["name"] = "0" * 16, "another"  # as if trained for another hand
    (run / "checkpoint.json").write_text(json.dumps(info))
    with pytest.raises(ValueError, match=r"trained for hand 'another' \(identity 0000000000000000\), but the dataset is of hand .* \(identity "):
        train(small_dataset, run, tiny_config(steps=3), resume=True, progress=False)
    assert json.loads((run / "checkpoint.json").read_text())["hand"]["name"] == "another"  # not relabelled


# ------------------------------------------------------------------ state.pt is the unit of truth
def test_a_stale_state_json_does_not_change_the_resume(small_dataset, tiny_run, tmp_path):
    # killed between state.pt and state.json: state.pt (atomic, whole) holds step 3, state.json an older step
    run = tmp_path / "stale"
    train_killed(small_dataset, run, tiny_config(), after=3)
    meta = json.loads((run / "state.json").read_text())
    (run / "state.json").write_text(json.dumps({**meta, "step": 1}))
    train(small_dataset, run, tiny_config(), resume=True, progress=False)
    strip = lambda rows: [",".join(r.split(",")[:2] + r.split(",")[3:]) for r in rows]  # noqa: E731 (drop wall time)
    assert strip((run / "losses.csv").read_text().splitlines()[1:]) == strip((tiny_run / "losses.csv").read_text().splitlines()[1:])


def test_a_run_of_two_processes_resumed_by_one_says_its_batch_shrinks(small_dataset, tmp_path):
    """A torchrun run of 2 resumed by a plain `mtnet train --resume` went on without a word,
    its global batch halved."""
    run = tmp_path / "was_two"
    train_killed(small_dataset, run, tiny_config(), after=3)
    state = torch.load(run / "state.pt", weights_only=True)
    state["ranks"] = [state["ranks"][0], state["ranks"][0]]  # as a run of 2 processes saves it
    torch.save(state, run / "state.pt")
    with pytest.warns(UserWarning, match=r"trained by 2 processes and goes on with 1: its global batch is now 1/2.*--nproc_per_node 2"):
        train(small_dataset, run, tiny_config(), resume=True, progress=False)


def test_an_old_format_state_whose_step_disagrees_is_refused(small_dataset, tmp_path):
    from mtnet.checkpoint import CheckpointError

    run = tmp_path / "old"
    train_killed(small_dataset, run, tiny_config(), after=3)
    state = torch.load(run / "state.pt", weights_only=True)
    del state["step"], state["ranks"]  # as saved before state.pt held them
    torch.save(state, run / "state.pt")
    meta = json.loads((run / "state.json").read_text())
    (run / "state.json").write_text(json.dumps({**meta, "step": 1}))
    with pytest.raises(CheckpointError, match=r"state.json: says step 1 but checkpoint.json says step 3.*--force"):
        train(small_dataset, run, tiny_config(), resume=True, progress=False)
    (run / "state.json").write_text("not json")
    with pytest.raises(CheckpointError, match=r"state.json: not valid JSON.*--force to delete the run"):
        train(small_dataset, run, tiny_config(), resume=True, progress=False)


def test_a_truncated_state_pt_names_the_file(small_dataset, tmp_path):
    from mtnet.checkpoint import CheckpointError

    run = tmp_path / "truncated"
    train(small_dataset, run, tiny_config(steps=3), progress=False)
    data = (run / "state.pt").read_bytes()
    (run / "state.pt").write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=r"state.pt: unreadable resume state.*restore state.pt from a backup, or pass --force"):
        train(small_dataset, run, tiny_config(steps=3), resume=True, progress=False)


def test_resume_before_the_first_checkpoint_purges_tensorboard_from_step_1(small_dataset, tmp_path, monkeypatch):
    import mtnet.train as mt

    run = tmp_path / "early"
    train_killed(small_dataset, run, tiny_config(), after=2)  # steps 1-2 logged, no checkpoint
    assert not (run / "state.pt").exists()
    purges, real = [], mt._tensorboard
    monkeypatch.setattr(mt, "_tensorboard", lambda out, purge_step=None: purges.append(purge_step) or real(out, purge_step))
    train(small_dataset, run, tiny_config(), resume=True, progress=False)
    assert purges == [1]  # the killed run's events from step 1 on are hidden, not shown twice


# ------------------------------------------------------------------ settings checked before anything is written
@pytest.mark.parametrize("over, message", [
    ({"steps": "ten"}, "steps must be an integer >= 1, not 'ten'"),
    ({"steps": 3.5}, "steps must be an integer >= 1, not 3.5"),
    ({"steps": 0}, "steps must be an integer >= 1, not 0"),
    ({"steps": -2}, "steps must be an integer >= 1, not -2"),
    ({"val_every": "x"}, "val_every must be an integer >= 0, not 'x'"),
    ({"runs_per_batch": 0}, "runs_per_batch must be an integer >= 1, not 0"),
    ({"checkpoint_every": 0}, "checkpoint_every must be an integer >= 1, not 0"),
    ({"lr": "fast"}, "lr must be a number > 0, not 'fast'"),
    ({"model": {"channels": 16}}, "model.channels must be a non-empty list of integers each >= 1, not 16"),
    ({"seed": "abc"}, "seed must be an integer >= 0, not 'abc'"),
    ({"threads": -1}, "threads must be null or an integer >= 1, not -1"),
    ({"loss": {"hard_negative_weight": "x"}}, "loss.hard_negative_weight must be a number >= 0, not 'x'"),
    ({"loss": {"weights": {"touch_map": 0.0}}}, "every loss has weight 0: nothing to train"),  # else a traceback at step 1
    ({"loss": {"ablate": "unaligned", "weights": {"kl_visual": 1.0, "infonce": 1.0}}}, "every loss has weight 0 or switched off by --ablate unaligned"),
    ({"stepz": 10}, "unknown training setting 'stepz'"),
    ({"preset": "xyz"}, "preset must be a string 'demo' or 'paper', not 'xyz'"),  # it was taken, and named the run "train xyz"
    ({"model": {"chanels": [4, 8]}}, "unknown training setting 'model.chanels'"),
])
def test_wrong_settings_are_refused_before_the_run_directory_is_made(small_dataset, tmp_path, over, message):
    from mtnet.train import ConfigError

    base = tiny_config().to_dict()
    for k, v in over.items():
        base[k] = {**base[k], **v} if isinstance(v, dict) and k in base else v
    run = tmp_path / "bad"
    with pytest.raises(ConfigError, match=re.escape(message)) as err:
        cfg = TrainConfig.from_dict(base)
        train(small_dataset, run, cfg, progress=False)
    assert isinstance(err.value, ValueError)
    assert not run.exists()
    # set on a config after it was made (as the CLI's --steps does), train() refuses it the same way
    if set(over) <= {"steps", "seed", "lr", "threads", "runs_per_batch", "checkpoint_every", "val_every"}:
        cfg = tiny_config()
        for k, v in over.items():
            setattr(cfg, k, v)
        with pytest.raises(ConfigError, match=re.escape(message)):
            train(small_dataset, run, cfg, progress=False)
        assert not run.exists()


def test_runs_longer_than_the_episodes_are_refused_before_the_run_directory_is_made(small_dataset, tmp_path):
    """The sampler refused them only after the run directory had been made: an empty one was left."""
    run = tmp_path / "long_runs"
    with pytest.raises(ValueError, match=r"no episode in the split is long enough for a run of 500 windows \(an episode of "
                                         r"\d+ frames or more at K = \d+\); lower run_length"):
        train(small_dataset, run, tiny_config(run_length=500), progress=False)
    assert not run.exists()


def test_a_val_episode_that_is_gone_is_refused_before_the_first_step(small_dataset, tmp_path):
    """The val split was first read at the first validation: a run trained all its steps
    (or up to val_every) and then failed, its checkpoint left without the state to resume."""
    import shutil

    data = tmp_path / "data"
    shutil.copytree(small_dataset, data)
    val = next(e for e in fmt.read_manifest(data)["episodes"] if e["split"] == "val")
    (data / val["file"]).unlink()
    run = tmp_path / "run"
    with pytest.raises(fmt.DatasetFormatError, match=re.escape(val["file"]) + ": file not found"):
        train(data, run, tiny_config(val_every=3), progress=False)
    assert not run.exists()
    train(data, run, tiny_config(val_every=0, steps=2), progress=False)  # without validation it is not read


def test_the_model_takes_the_datasets_frame_size_and_says_so(small_dataset, tmp_path):
    """A config's image size was replaced by the dataset's without a word."""
    small = {**TINY["model"], "image_height": 60, "image_width": 80}
    with pytest.warns(UserWarning, match=r"the model takes the dataset's 160 x 120 frames, not the 80 x 60 of its settings"):
        train(small_dataset, tmp_path / "run", tiny_config(steps=1, val_every=0, model=small), progress=False)
    assert read_info(tmp_path / "run")["model_config"]["image_width"] == 160
    # the command line says it in one line, as its other messages (Python's form gave the library's file and source line)
    config = tmp_path / "small.json"
    config.write_text(json.dumps({**TINY, "steps": 1, "val_every": 0, "model": small}))
    res = run_cli("train", "--data", str(small_dataset), "--out", str(tmp_path / "cli"), "--config", str(config), "--quiet")
    assert res.returncode == 0, res.stderr
    assert "warning: the model takes the dataset's 160 x 120 frames" in res.stderr and "UserWarning" not in res.stderr


def test_resume_with_nothing_to_resume_says_so(small_dataset, tmp_path):
    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({**TINY, "steps": 1, "val_every": 0}))
    res = run_cli("train", "--data", str(small_dataset), "--out", str(tmp_path / "new"), "--config", str(config), "--resume", "--quiet")
    assert res.returncode == 0 and "no checkpoint to resume in" in res.stderr and "the run starts from step 0" in res.stderr


def test_every_setting_has_a_rule():
    from dataclasses import fields

    from mtnet.data.augment import AugmentConfig
    from mtnet.losses import LossConfig
    from mtnet.train import _RULES

    for name, kind in (("train", TrainConfig), ("model", MTNetConfig), ("loss", LossConfig), ("augment", AugmentConfig)):
        names = {f.name for f in fields(kind)} - ({"model", "loss", "augment"} if kind is TrainConfig else set())
        assert names == set(_RULES[name]), name


def test_cli_wrong_setting_is_one_line_and_writes_nothing(small_dataset, tmp_path):
    config = tmp_path / "bad.json"
    config.write_text(json.dumps({**TINY, "model": {"channels": 16}}))
    run = tmp_path / "cli_bad"
    res = run_cli("train", "--data", str(small_dataset), "--out", str(run), "--config", str(config), "--quiet")
    assert res.returncode != 0 and "model.channels must be a non-empty list of integers" in res.stderr and "Traceback" not in res.stderr
    assert not run.exists()


KILL_SCRIPT = """
import sys
import mtnet.train as mt
from mtnet.cli import main
real, calls = mt.optimiser_step, []
def step(*a, **k):
    if len(calls) == int(sys.argv[1]):
        raise SystemExit("killed")
    calls.append(1)
    return real(*a, **k)
mt.optimiser_step = step
main(sys.argv[2:])
"""


def test_torchrun_resumed_run_is_the_run_never_interrupted(small_dataset, tmp_path):
    """Both ranks' samplers are saved and restored: 2 processes killed after
    step 2 and resumed train the weights of 4 steps uninterrupted. Every rank
    takes part in the validation at step 2, which draws from its torch
    generator (it loads the checkpoint): the states are saved after it."""
    from safetensors.torch import load_file

    config = tmp_path / "tiny.json"
    config.write_text(json.dumps({**TINY, "steps": 4, "checkpoint_every": 2, "val_every": 2}))
    script = tmp_path / "killed_train.py"
    script.write_text(KILL_SCRIPT)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}

    def torchrun(*argv):
        return subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2", *argv],
                              capture_output=True, text=True, env=env, timeout=300)

    args = lambda run: ["train", "--data", str(small_dataset), "--out", str(run), "--config", str(config), "--quiet"]  # noqa: E731
    whole, resumed = tmp_path / "whole", tmp_path / "resumed"
    res = torchrun("-m", "mtnet", *args(whole))
    assert res.returncode == 0, res.stderr[-3000:]
    res = torchrun(str(script), "2", *args(resumed))
    assert res.returncode != 0 and json.loads((resumed / "state.json").read_text())["processes"] == 2
    res = torchrun("-m", "mtnet", *args(resumed), "--resume")
    assert res.returncode == 0, res.stderr[-3000:]
    a, b = load_file(str(whole / "model.safetensors")), load_file(str(resumed / "model.safetensors"))
    assert all(torch.equal(a[k], b[k]) for k in a)


# ------------------------------------------------------------------ the device
@pytest.mark.skipif(torch.cuda.is_available(), reason="a machine without CUDA")
def test_cuda_asked_for_without_one_is_refused_before_anything_is_written(small_dataset, tmp_path):
    run = tmp_path / "run"
    with pytest.raises(ValueError, match=r"device 'cuda': CUDA is not available .*train with --device cpu"):
        train(small_dataset, run, tiny_config(), progress=False, device="cuda")
    with pytest.raises(ValueError, match=r"device 'tpu': give cpu, cuda, cuda:N or auto"):
        train(small_dataset, run, tiny_config(), progress=False, device="tpu")
    assert not run.exists()
    res = run_cli("train", "--data", str(small_dataset), "--out", str(run), "--steps", "1", "--device", "cuda:0", "--quiet")
    assert res.returncode != 0 and "Error: device 'cuda:0': CUDA is not available" in res.stderr and "Traceback" not in res.stderr
    assert not run.exists()


def test_the_paper_preset_on_a_cpu_says_it_is_meant_for_a_gpu(small_dataset, tmp_path):
    # the warning is the full-size encoder's (its widths), not the name's: the paper preset's name on
    # the tiny model said its step would take tens of seconds, for a step of under one
    import warnings

    from mtnet.train import preset

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        train(small_dataset, tmp_path / "named", tiny_config(preset="paper", steps=1, val_every=0), progress=False, device="cpu")
    wide = {**TINY["model"], "channels": list(preset("paper").model.channels)}
    with pytest.warns(UserWarning, match=r"the paper preset's model is the full-size one, meant for a GPU.*--device cuda"):
        train(small_dataset, tmp_path / "paper", tiny_config(steps=1, val_every=0, model=wide), progress=False, device="cpu")
    assert read_info(tmp_path / "paper")["step"] == 1
