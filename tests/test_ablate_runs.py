"""`mtnet ablate` keeps only the runs it was asked for, checks the dataset
before training, and tabulates every finished run under OUT."""

import json
import shutil

import pytest
import torch
from click.testing import CliRunner

from mtnet.ablate import ablation_table, run_ablation, summarise
from mtnet.cli import main
from mtnet.models.mtnet import MTNetConfig
from mtnet.train import TrainConfig

TINY = {"steps": 2, "runs_per_batch": 2, "run_length": 4, "warmup_steps": 1, "log_every": 1, "checkpoint_every": 2, "threads": 1, "val_every": 0,
        "model": {"channels": [4, 8], "blocks_per_stage": 1, "feature_dim": 16, "latent_dim": 8, "tactile_hidden": [8, 16], "decoder_hidden": 16, "contrast_dim": 8}}


def tiny(**over) -> TrainConfig:
    d = {**json.loads(json.dumps(TINY)), **over}
    return TrainConfig.from_dict({**TrainConfig().to_dict(), **{k: v for k, v in d.items() if k != "model"}, "model": {**MTNetConfig().to_dict(), **d["model"]}})


@pytest.fixture(scope="module")
def ablation(small_dataset, tmp_path_factory):
    """One finished run, none/seed_0, of 2 steps."""
    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("abl") / "abl"
    run_ablation(small_dataset, out, tiny(), seeds=[0], variants=["none"], progress=False)
    return out


def copy_dataset(src, dst, edit=None):
    shutil.copytree(src, dst)
    if edit:
        manifest = json.loads((dst / "dataset.json").read_text())
        edit(manifest)
        (dst / "dataset.json").write_text(json.dumps(manifest))
    return dst


def test_a_finished_run_of_other_settings_is_refused_before_anything_trains(small_dataset, ablation):
    done = ablation / "none" / "seed_0" / "eval_test.json"
    before = done.read_text()
    # unaligned/seed_0 would be trained first: the refusal of none/seed_0 comes before it
    with pytest.raises(ValueError, match=r"none/seed_0 holds a run made otherwise than asked \(steps: run 2, asked 3\).*another --out"):
        run_ablation(small_dataset, ablation, tiny(steps=3), seeds=[0], variants=["unaligned", "none"], progress=False)
    assert not (ablation / "unaligned").exists() and done.read_text() == before
    # the CLI: one line, exit 1, the same keys named
    res = CliRunner().invoke(main, ["ablate", "--data", str(small_dataset), "--out", str(ablation), "--seeds", "1", "--variant", "none",
                                    "--quiet"])  # the demo preset's settings, not the run's
    assert res.exit_code == 1 and "steps: run 2, asked 4000" in res.output and "Traceback" not in res.output
    assert done.read_text() == before


def test_a_finished_run_on_another_dataset_is_refused_and_a_moved_copy_is_not(small_dataset, ablation, tmp_path):
    moved = copy_dataset(small_dataset, tmp_path / "moved")
    summary = run_ablation(moved, ablation, tiny(), seeds=[0], variants=["none"], progress=False)  # the same manifest: the same data
    assert summary["none"]["seeds"] == [0]
    other = copy_dataset(small_dataset, tmp_path / "other", lambda m: m.update(name="another"))
    with pytest.raises(ValueError, match=r"dataset\.name: run 'small', asked 'another'"):
        run_ablation(other, ablation, tiny(), seeds=[0], variants=["none"], progress=False)


def test_a_run_scored_before_datasets_were_identified_is_checked_by_its_path(small_dataset, ablation, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(ablation / "none", old / "none")
    done = old / "none" / "seed_0" / "eval_test.json"
    result = json.loads(done.read_text())
    del result["dataset"]  # as an eval_test.json written before it was recorded
    done.write_text(json.dumps(result))
    run_ablation(small_dataset, old, tiny(), seeds=[0], variants=["none"], progress=False)  # its own path: kept
    with pytest.raises(ValueError, match=r"dataset\.path: run '.*small', asked '.*moved'"):
        run_ablation(copy_dataset(small_dataset, tmp_path / "moved"), old, tiny(), seeds=[0], variants=["none"], progress=False)


def test_each_call_tabulates_every_finished_run_and_records_the_settings(small_dataset, ablation, tmp_path):
    out = tmp_path / "abl"
    shutil.copytree(ablation, out)
    summary = run_ablation(small_dataset, out, tiny(), seeds=[1], variants=["none"], progress=False)  # one run per process
    saved = json.loads((out / "ablation.json").read_text())
    assert summary["none"]["seeds"] == saved["none"]["seeds"] == [0, 1]  # seed 0, trained before, is still in the table
    settings = saved["settings"]
    assert settings["config"]["steps"] == 2 and "seed" not in settings["config"] and not settings["differ"]
    assert settings["dataset"]["name"] == "small" and settings["dataset"]["manifest_sha256"]
    table = (out / "ablation.md").read_text()
    assert "| 2 (seeds 0, 1) |" in table and "2 steps" in table and "mean ± sample SD over the seeds" in table
    # a run of other settings in another variant is tabulated with them, with a warning and the differences listed
    run_ablation(small_dataset, out, tiny(steps=3), seeds=[0], variants=["unaligned"], progress=False)
    res = CliRunner().invoke(main, ["ablate", "--out", str(out), "--report"])
    assert res.exit_code == 0 and "warning: the tabulated runs differ in steps" in res.stderr
    table = (out / "ablation.md").read_text()
    assert "differ in these settings" in table and "- `steps`: unaligned/seed_0 3, none/seed_0 2, none/seed_1 2" in table
    assert json.loads((out / "ablation.json").read_text())["settings"]["differ"]["steps"] == {"unaligned/seed_0": 3, "none/seed_0": 2, "none/seed_1": 2}
    # a run copied in without its training config is named as such, not compared key by key
    (out / "no_relational" / "seed_0").mkdir(parents=True)
    shutil.copy(out / "none" / "seed_1" / "eval_test.json", out / "no_relational" / "seed_0")
    res = CliRunner().invoke(main, ["ablate", "--out", str(out), "--report"])
    differ = json.loads((out / "ablation.json").read_text())["settings"]["differ"]
    assert res.exit_code == 0 and set(differ) == {"steps", "train_config"} and differ["train_config"] == {"no_relational/seed_0": "(not recorded)"}


@pytest.mark.parametrize("damage, words", [
    ("{", "not valid JSON"),
    ("[]", "not an object"),
    ("{}", "none of nrmse"),
    ('{"t_iou": "high"}', "'t_iou' is not a number"),
])  # fmt: skip
def test_a_damaged_evaluation_is_named_not_a_traceback_or_a_row_of_nothing(ablation, tmp_path, damage, words):
    """A run's eval_test.json that is not JSON was an error naming no file, a JSON list an
    AttributeError's traceback, and an empty object a row of n/a in the table."""
    out = tmp_path / "abl"
    shutil.copytree(ablation, out)
    done = out / "none" / "seed_0" / "eval_test.json"
    done.write_text(damage)
    res = CliRunner().invoke(main, ["ablate", "--out", str(out), "--report"])
    assert res.exit_code == 1 and isinstance(res.exception, SystemExit), res.output
    assert f"{done}: " in res.stderr and words in res.stderr and "delete it" in res.stderr and "Traceback" not in res.output


def empty_test_split(m):
    for e in m["episodes"]:
        if e["split"] == "test":
            e["split"] = "train"


def short_train_split(m):
    for e in m["episodes"]:
        if e["split"] == "train":
            e["frames"] = 3  # below one window (5 frames)


@pytest.mark.parametrize("split, edit", [("test", empty_test_split), ("train", short_train_split)])
def test_a_dataset_without_a_usable_split_is_refused_before_training(small_dataset, tmp_path, split, edit):
    data = copy_dataset(small_dataset, tmp_path / "d", edit)
    out = tmp_path / "abl"
    with pytest.raises(ValueError, match=rf"no episode of split '{split}' has the 5 frames of one window"):
        run_ablation(data, out, tiny(), seeds=[0], variants=["none"], progress=False)
    assert not out.exists()  # nothing trained


def test_the_table_explains_its_cells_and_prints_the_papers_small_sds():
    run = {"t_iou": 0.2, "w_f1": 0.5, "nrmse": 0.01, "s_cossim": 0.1, "s_ccc": 0.2}
    table = ablation_table(summarise({"none": [run]}))
    assert "Each cell: mean ± sample SD over the seeds; a cell of one seed shows its value alone." in table
    assert "| Aligned MTNet | 0.0102 ± < 0.0001 | 0.6097 ± 0.0010 |" in table and "± 0.0000" not in table


def test_ablate_refuses_seeds_beside_seed(tmp_path):
    """--seeds was ignored beside --seed: --seeds 5 --seed 1 trained seed 1 alone without a word."""
    res = CliRunner().invoke(main, ["ablate", "--data", str(tmp_path), "--out", str(tmp_path / "abl"), "--seeds", "5", "--seed", "1"])
    assert res.exit_code == 2 and "--seeds 5 and --seed 1 both given" in res.output
    assert not (tmp_path / "abl").exists()
