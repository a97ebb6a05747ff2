"""The ``mtnet`` command line."""

from __future__ import annotations

import json
import os
import sys
import warnings
from functools import wraps
from pathlib import Path

import click
from click.core import ParameterSource

from mtnet import __version__


# What Ctrl+C leaves, by command (the others write their outputs whole at the end, or not at all)
INTERRUPTED = {
    "data_generate": "the finished episodes are kept: the same command again resumes where it stopped",
    "train_cmd": "the run keeps its last checkpoint: the same command with --resume goes on from it",
    "ablate_cmd": "the finished runs are kept: the same command again trains only the rest",
}


def friendly_errors(func):
    """Turn the package's own errors into one clear line, not a traceback."""
    interrupted = INTERRUPTED.get(func.__name__, "no output was left half-written")

    @wraps(func)
    def wrapper(*args, **kwargs):
        from mtnet.data.format import DatasetFormatError
        from mtnet.hand.description import HandFormatError

        try:
            return func(*args, **kwargs)
        except KeyboardInterrupt:  # click's own answer is "Aborted!" and exit 1; a shell's is 128 + SIGINT
            click.echo(f"interrupted (Ctrl+C); {interrupted}", err=True)
            sys.exit(130)
        except BrokenPipeError:  # the reader left (`| head`): stop quietly, as a shell's tools do (128 + SIGPIPE)
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # nor fail flushing what is left, at exit
            sys.exit(141)
        except (DatasetFormatError, HandFormatError, ValueError) as exc:
            # CheckpointError and PredictionInputError are ValueErrors too
            raise click.ClickException(str(exc)) from None
        except OSError as exc:  # ours (a run already there), or the system's (a full disk, a read-only place)
            if exc.filename and exc.strerror:
                message = f"{exc.filename}: {exc.strerror}"
            else:
                message = exc.strerror or str(exc)
            raise click.ClickException(message) from None
        except RuntimeError as exc:
            from mtnet.sim.render import RenderError

            if isinstance(exc, RenderError):
                raise click.ClickException(str(exc)) from None
            raise

    return wrapper


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mtnet")
def main() -> None:
    """Mirror Touch: predict a robot hand's touch from what a camera sees."""
    warnings.showwarning = _plain_warning


_default_showwarning = warnings.showwarning


def _plain_warning(message, category, filename, lineno, file=None, line=None):
    """mtnet's own warnings as one line, ``warning: ...``, as the commands' other messages are
    (Python's form gave the library's file, line and a line of its source); others as Python shows them."""
    if issubclass(category, UserWarning) and Path(filename).resolve().is_relative_to(Path(__file__).resolve().parent):
        print(f"warning: {message}", file=file or sys.stderr)
    else:
        _default_showwarning(message, category, filename, lineno, file, line)


# --------------------------------------------------------------------- data
@main.group()
def data() -> None:
    """Make, inspect, preview and import visuo-tactile datasets."""


@data.command("generate")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path), help="Dataset directory to create (or resume).")
@click.option("--episodes", default=2000, show_default=True, help="VT episodes (robot hand).")  # = generate.DEFAULT_EPISODES
@click.option("--hand-sequences", default=None, type=int, help="Hand-dataset sequences (a human reproducing a VT episode) [default: 100, or every episode when there are fewer].")
@click.option("--seed", default=0, show_default=True, type=click.IntRange(min=0), help="Dataset seed: same seed, same arrays.")
@click.option("--width", default=160, show_default=True)
@click.option("--height", default=120, show_default=True)
@click.option("--shadows/--no-shadows", default=False, show_default=True, help="The key light casts shadows (off by default: docs/model.md, run 35).")
@click.option("--antialias", default=0, show_default=True, type=click.IntRange(0, 16), help="Multisamples per pixel: edges shaded by the share of each pixel they cover, as a camera integrates light (0: off, aliased).")
@click.option("--workers", default=None, type=int, help="Processes [default: all cores].")
@click.option("--hand", "hand_file", default=None, type=click.Path(dir_okay=False, exists=True, path_type=Path), help="A hand description JSON [default: the built-in robot hand].")
@click.option("--force", is_flag=True, help="Delete an existing dataset made with other settings, or holding imported recordings, and start over.")
@click.option("--ignore-disk-space", is_flag=True, help="Go ahead even when the dataset's estimated size clearly exceeds the free disk space.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@friendly_errors
def data_generate(out, episodes, hand_sequences, seed, width, height, shadows, antialias, workers, hand_file, force, ignore_disk_space, quiet):
    """Generate the synthetic VT and Hand datasets (resumable)."""
    import time

    from mtnet.data.generate import DEFAULT_HAND_SEQUENCES, GenerateConfig, generate
    from mtnet.data.info import dataset_info, format_info
    from mtnet.hand.description import HandDescription

    hand = HandDescription.load(hand_file) if hand_file else None
    if hand_sequences is None:  # each sequence reproduces its own episode: no more than there are
        hand_sequences = min(DEFAULT_HAND_SEQUENCES, max(episodes, 0))
    cfg = GenerateConfig(episodes=episodes, hand_sequences=hand_sequences, seed=seed, width=width, height=height, shadows=shadows, antialias=antialias)
    start = time.perf_counter()
    generate(out, cfg, hand=hand, workers=workers, progress=not quiet, force=force, check_space=not ignore_disk_space)
    if not quiet:
        click.echo(f"wrote {out} in {time.perf_counter() - start:.1f} s")
        click.echo(format_info(dataset_info(out)))


@data.command("info")
@click.argument("root", type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print JSON.")
@friendly_errors
def data_info(root, as_json):
    """Counts, splits and per-sensor contact statistics of a dataset."""
    from mtnet.data.info import dataset_info, format_info

    info = dataset_info(root)
    click.echo(json.dumps(info, indent=1) if as_json else format_info(info))


@data.command("preview")
@click.argument("root", type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--out", "out", default=None, type=click.Path(file_okay=False, path_type=Path), help="Output directory [default: ROOT/preview].")
@click.option("--episodes", default=4, show_default=True, help="VT episodes on the contact sheet.")
@click.option("--video-episode", default=None, type=int, help="Episode id for the MP4 [default: one with contact].")
@friendly_errors
def data_preview(root, out, episodes, video_episode):
    """A contact-sheet PNG and short MP4s of episodes with their tactile maps.

    An episode file that cannot be read is named, with what is wrong with it,
    and others are shown in its place; the command then exits with status 1,
    after writing the preview of the rest."""
    from mtnet.data.preview import PreviewIncomplete, write_preview

    try:
        paths = write_preview(root, out, n_episodes=episodes, video_episode=video_episode)
    except PreviewIncomplete as exc:
        for p in exc.written.values():
            click.echo(str(p))
        raise click.ClickException(str(exc)) from None
    for p in paths.values():
        click.echo(str(p))


class _ImportCommand(click.Command):
    """The import command, whose --help ends with the accepted files
    (``importer.IMPORT_HELP``), read only when --help is asked for."""

    def format_epilog(self, ctx, formatter):
        from mtnet.data.importer import IMPORT_HELP

        self.epilog = "\b\n" + IMPORT_HELP  # \b: click keeps the lines as they are
        super().format_epilog(ctx, formatter)


@data.command("import", cls=_ImportCommand)
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path), help="Dataset directory (created if missing).")
@click.option("--video", default=None, type=click.Path(dir_okay=False, exists=True, path_type=Path), help="A video file of the recording.")
@click.option("--frames", "frames_dir", default=None, type=click.Path(file_okay=False, exists=True, path_type=Path), help="Or a directory of image frames (sorted by name).")
@click.option("--tactile", required=True, type=click.Path(dir_okay=False, exists=True, path_type=Path), help="Forces: .npy (T,N,3) or (T,N), .npz with 'forces', or .csv (T rows, N*3 columns).")
@click.option("--contact", default=None, type=click.Path(dir_okay=False, exists=True, path_type=Path), help="Optional (T,S) contact states [default: from forces].")
@click.option("--joints", default=None, type=click.Path(dir_okay=False, exists=True, path_type=Path), help="Optional (T,J) joint angles.")
@click.option("--hand", "hand_file", default=None, type=click.Path(dir_okay=False, exists=True, path_type=Path), help="Hand description JSON [default: the dataset's own hand when appending, the built-in robot hand for a new dataset]; when appending, a given hand must be the dataset's.")
@click.option("--split", default="train", type=click.Choice(["train", "val", "test"]), show_default=True)
@click.option("--fps", default=None, type=float, help="Frame rate of the tactile array, when it differs from the video's: 30, with a video of another rate, resamples the video to the rows (tactile rows at other rates are resampled to 30 Hz first, by you).")
@click.option("--name", default=None, help="Free-text name of the recording [default: the video's or frames folder's name]; a dataset holds each name once.")
@click.option("--width", default=None, type=click.IntRange(min=8), help="A new dataset's frame width [default: the recording's; with --height alone, kept in proportion]. Appending resizes to the dataset's size.")
@click.option("--height", default=None, type=click.IntRange(min=8), help="A new dataset's frame height (the demo model's are 160 x 120).")
@friendly_errors
def data_import(out, video, frames_dir, tactile, contact, joints, hand_file, split, fps, name, width, height):
    """Add a recording (video or frames + tactile array) to a dataset.

    Frames and tactile rows pair one to one at 30 Hz, unless --fps 30 asks to
    resample a video of another rate. Every input is checked (decoded, shapes
    against the hand, NaN, no negative normal forces, joints within the hand's
    limits, the aspect ratio when appending) before anything is written; a
    refused import leaves the dataset as it was.
    """
    from mtnet.data.importer import format_result, import_recording

    if (video is None) == (frames_dir is None):
        raise click.UsageError("give exactly one of --video or --frames")
    # the path, not the loaded hand: the importer loads it and names the file in its errors
    result = import_recording(out, video=video, frames_dir=frames_dir, tactile=tactile, hand=hand_file, contact=contact, joints=joints, split=split, fps=fps, name=name,
                             width=width, height=height)
    click.echo(format_result(result))


# --------------------------------------------------------------------- models
def _merge_into(base: dict, overrides: dict, where: str, path: str = "") -> None:
    """Lay ``overrides`` over ``base`` in place, object by object: a nested
    object (``model``, ``loss``, ``loss.weights``) changes only the keys it
    names and keeps the others."""
    for key, value in overrides.items():
        name = f"{path}{key}"
        if isinstance(base.get(key), dict):
            if not isinstance(value, dict):
                raise ValueError(f"{where}: {name} must be a JSON object")
            _merge_into(base[key], value, where, f"{name}.")
        else:
            base[key] = value


def _train_config(preset_name: str, config_file: Path | None):
    """A preset, with the fields of a JSON file (if given) laid over it."""
    from mtnet.train import TrainConfig, preset

    cfg = preset(preset_name)
    if config_file:
        merged = cfg.to_dict()
        from mtnet.io import read_json

        overrides = read_json(config_file)
        if not isinstance(overrides, dict):
            raise ValueError(f"{config_file}: must hold one JSON object of TrainConfig fields")
        _merge_into(merged, overrides, str(config_file))
        try:
            cfg = TrainConfig.from_dict(merged)
        except TypeError as exc:
            raise ValueError(f"{config_file}: {exc}") from None
    return cfg


@main.command("train")
@click.option("--data", required=True, type=click.Path(file_okay=False, exists=True, path_type=Path), help="Dataset directory (its train split).")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path), help="Run directory for checkpoints and logs.")
@click.option("--preset", default="demo", type=click.Choice(["demo", "paper"]), show_default=True)
@click.option("--config", "config_file", default=None, type=click.Path(dir_okay=False, exists=True, path_type=Path), help="JSON of TrainConfig fields overriding the preset.")
@click.option("--ablate", default=None, type=click.Choice(["none", "unaligned", "no_distribution", "no_representational", "no_relational"]), help="Table S1 variant.")
@click.option("--seed", default=None, type=click.IntRange(min=0), help="Training seed: the same seed, data and settings give the same weights [default: the config's, 0].")
@click.option("--steps", default=None, type=click.IntRange(min=1), help="Override the preset's step count.")
@click.option("--resume", is_flag=True, help="Continue from the run directory's last checkpoint.")
@click.option("--force", is_flag=True, help="Delete a run already in --out and start over (without it, or --resume, such a run is refused).")
@click.option("--device", default="auto", show_default=True, help="cpu, cuda, cuda:N, or auto: CUDA where torch has it, else the CPU. Not a setting of the run: a resume may change it.")
@click.option("--quiet", is_flag=True, help="No progress bar.")
@friendly_errors
def train_cmd(data, out, preset, config_file, ablate, seed, steps, resume, force, device, quiet):
    """Train MTNet (progress bar; losses to CSV, TensorBoard and a PNG)."""
    from mtnet.train import train

    cfg = _train_config(preset, config_file)
    if ablate:
        cfg.loss.ablate = ablate
    if seed is not None:
        cfg.seed = seed
    if steps is not None:
        cfg.steps = steps
    if resume and force:
        raise click.UsageError("--resume continues the run in --out and --force deletes it: give one of them")
    from mtnet.io import writable_dir

    writable_dir(out)
    if resume and not (out / "checkpoint.json").exists() and not (out / "state.pt").exists():
        click.echo(f"no checkpoint to resume in {out}: the run starts from step 0", err=True)
    run = train(data, out, cfg, resume=resume, progress=not quiet, force=force, device=device)
    if int(os.environ.get("RANK", "0")) == 0:  # under torchrun every rank gets here; rank 0 wrote the run
        click.echo(f"checkpoint and logs in {run}")


@main.command("eval")
@click.option("--checkpoint", default=None, type=click.Path(exists=True, path_type=Path), help="Run directory [default: the shipped demo model].")
@click.option("--data", required=True, type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--split", default="test", type=click.Choice(["train", "val", "test"]), show_default=True)
@click.option("--json", "json_file", default=None, type=click.Path(dir_okay=False, path_type=Path), help="Write the metrics as JSON.")
@click.option("--markdown", default=None, type=click.Path(dir_okay=False, path_type=Path), help="Write the metrics table as Markdown.")
@click.option("--figures", default=None, type=click.Path(file_okay=False, path_type=Path),
              help="Directory for prediction-versus-truth figures (the paper's Fig. 2b), drawn after the JSON and Markdown are written.")
@click.option("--figure-episodes", "n_figures", default=None, type=click.IntRange(min=1),
              help="With --figures: how many episodes with a touch to draw, the split's first, seen and unseen objects alternately [default: 3].")
@click.option("--figure-episode", "figure_ids", multiple=True, type=click.IntRange(min=0),
              help="With --figures: draw this episode id instead (repeatable).")
@click.option("--quiet", is_flag=True)
@friendly_errors
def eval_cmd(checkpoint, data, split, json_file, markdown, figures, n_figures, figure_ids, quiet):
    """The five metrics on a split: overall, per sensor, seen vs unseen objects."""
    from mtnet.evaluate import evaluate, markdown_table
    from mtnet.io import writable_dir, writable_path

    if figures is None and (figure_ids or n_figures is not None):
        raise click.UsageError("--figure-episodes and --figure-episode choose the figures of --figures: give --figures DIR too")
    if figure_ids and n_figures is not None:  # the ids were drawn and the count ignored, without a word
        raise click.UsageError("give --figure-episodes N (the first N episodes with a touch) or --figure-episode ID (those named), not both")
    if json_file is not None and markdown is not None and json_file.resolve() == markdown.resolve():  # the table overwrote the JSON
        raise click.UsageError(f"--json and --markdown both name {json_file}: give each its own file")
    for path in (json_file, markdown):  # before the evaluation, not after it
        if path is not None:
            writable_path(path)
    if figures is not None:
        writable_dir(figures)
    result = evaluate(checkpoint, data, split=split, figures=figures, n_figures=n_figures or 3, figure_ids=figure_ids or None,
                      progress=not quiet, json_path=json_file, markdown_path=markdown)
    _warn_skipped(result)
    for warning in result.get("warnings") or []:
        click.echo(f"warning: {warning}", err=True)
    if figures is not None and not result.get("figures"):
        why = (f"the episodes named are shorter than the {result.get('window_frames')} frames of one window, so have no prediction"
               if figure_ids else f"no episode of split {split!r} has a touch in its scored frames")
        click.echo(f"no figure drawn: {why}", err=True)
    click.echo(markdown_table(result))


def _warn_skipped(result: dict) -> None:
    skipped = result.get("skipped_short_episodes") or []
    if skipped:
        click.echo(f"warning: {len(skipped)} episode(s) shorter than the {result.get('window_frames')} frames of one window were "
                   f"skipped (ids {', '.join(map(str, skipped[:20]))}{', ...' if len(skipped) > 20 else ''}); "
                   f"{result['episodes']} scored", err=True)


@main.command("diagnose")
@click.option("--checkpoint", default=None, type=click.Path(exists=True, path_type=Path), help="Run directory [default: the shipped demo model].")
@click.option("--data", required=True, type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--split", default="val", type=click.Choice(["train", "val", "test"]), show_default=True)
@click.option("--episodes", default=100, show_default=True, type=click.IntRange(min=1), help="The split's first N episodes.")
@click.option("--json", "json_file", default=None, type=click.Path(dir_okay=False, path_type=Path), help="Write the figures as JSON.")
@click.option("--quiet", is_flag=True)
@friendly_errors
def diagnose_cmd(checkpoint, data, split, episodes, json_file, quiet):
    """The five metrics of each decode path (prior, visual and tactile posteriors): where the touch is lost."""
    import json

    from mtnet.diagnose import diagnose_paths, paths_table
    from mtnet.io import atomic_write_text, writable_path

    if json_file:
        writable_path(json_file)  # before the work, not after it
    result = diagnose_paths(checkpoint, data, split=split, episodes=episodes, progress=not quiet)
    _warn_skipped(result)
    if json_file:
        atomic_write_text(Path(json_file), json.dumps(result, indent=1))
    click.echo(paths_table(result))


@main.command("manifold")
@click.option("--checkpoint", "checkpoints", multiple=True, type=click.Path(exists=True, path_type=Path),
              help="Run directory (repeatable, one row each) [default: the shipped demo model].")
@click.option("--name", "names", multiple=True, help="A name for each --checkpoint, in order [default: the run directory's name].")
@click.option("--untrained/--no-untrained", default=True, show_default=True,
              help="Add the first checkpoint's architecture at its training seed's initial weights (the paper's untrained MTNet).")
@click.option("--data", required=True, type=click.Path(file_okay=False, exists=True, path_type=Path))
@click.option("--split", default="test", type=click.Choice(["train", "val", "test"]), show_default=True)
@click.option("--episodes", default=None, type=click.IntRange(min=1), help="The split's first N episodes [default: all].")
@click.option("--per-sensor", default=150, show_default=True, type=click.IntRange(min=2), help="At most this many isolated-touch frames of each sensor.")
@click.option("--seed", default=0, show_default=True, type=int, help="Draws the frames and seeds t-SNE.")
@click.option("--out", required=True, type=click.Path(file_okay=False, path_type=Path), help="Directory for manifold.json, .md and the figures.")
@click.option("--quiet", is_flag=True)
@friendly_errors
def manifold_cmd(checkpoints, names, untrained, data, split, episodes, per_sensor, seed, out, quiet):
    """The paper's manifold analysis: silhouette, CKA, t-SNE and similarity of Z_v and Z_t at isolated touches."""
    from mtnet.checkpoint import load_checkpoint
    from mtnet.data.format import load_hand
    from mtnet.io import writable_dir
    from mtnet.manifold_report import UNTRAINED, analyse, markdown, untrained_like, write_report
    from mtnet.predict import demo_checkpoint

    if names and len(names) != len(checkpoints):
        raise click.UsageError(f"{len(names)} --name for {len(checkpoints)} --checkpoint: give one name per checkpoint, or none")
    paths = list(checkpoints) or [demo_checkpoint()]
    labels = list(names) or [p.resolve().name if p.is_dir() else p.resolve().parent.name for p in paths]
    if len(set(labels)) != len(labels) or UNTRAINED in labels:
        raise click.UsageError(f"the models' names must differ, and not be {UNTRAINED!r}: {', '.join(labels)} (name them with --name)")
    writable_dir(out)  # before the work, not after it
    hand = load_hand(data)
    models = {}
    for label, path in zip(labels, paths):
        model, info = load_checkpoint(path, hand=hand)
        if untrained and not models:
            models[UNTRAINED] = (untrained_like(model, info), info, path)
        models[label] = (model.eval(), info, path)
    result, arrays = analyse(models, data, hand, split=split, episodes=episodes, per_sensor=per_sensor, seed=seed, progress=not quiet)
    figures = write_report(result, arrays, hand.sensor_names, out, seed=seed)
    click.echo(markdown(result))
    click.echo(f"wrote {out / 'manifold.json'}, {out / 'manifold.md'} and {', '.join(f.name for f in figures)}")


@main.command("ablate")
@click.option("--data", default=None, type=click.Path(file_okay=False, exists=True, path_type=Path), help="Dataset directory (required unless --report).")
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path))
@click.option("--seeds", default=3, show_default=True, type=click.IntRange(min=1), help="Runs per variant (seeds 0 .. N-1).")
@click.option("--seed", "only_seeds", multiple=True, type=click.IntRange(min=0), help="Only these seeds (repeatable) instead of 0 .. N-1, so several processes can share the work; not with --seeds.")
@click.option("--preset", default="demo", type=click.Choice(["demo", "paper"]), show_default=True)
@click.option("--steps", default=None, type=click.IntRange(min=1), help="Override the preset's step count.")
@click.option("--config", "config_file", default=None, type=click.Path(dir_okay=False, exists=True, path_type=Path), help="JSON of TrainConfig fields overriding the preset.")
@click.option("--variant", "variants", multiple=True, type=click.Choice(["unaligned", "no_distribution", "no_representational", "no_relational", "none"]), help="Only these variants (none: the aligned MTNet, all eleven losses) [default: all five].")
@click.option("--report", is_flag=True, help="Train nothing: tabulate every finished run under --out (any variants and seeds).")
@click.option("--quiet", is_flag=True)
@friendly_errors
def ablate_cmd(data, out, seeds, only_seeds, preset, steps, config_file, variants, report, quiet):
    """Table S1: train and evaluate the five variants over N seeds (resumable).

    A run already in --out is kept only if it was made with the settings and
    on the dataset asked for (else the command stops before training). Every
    finished run under --out is tabulated (OUT/ablation.md, .json, .png),
    with a warning where their settings differ."""
    from mtnet.ablate import ablation_table, finished_runs, run_ablation, settings_warning, write_summary
    from mtnet.io import writable_dir

    writable_dir(out)  # before any run is trained
    if report:
        summary = write_summary(out, finished_runs(out))
    else:
        if data is None:
            raise click.UsageError("--data is required to train (or pass --report to tabulate finished runs)")
        if only_seeds and click.get_current_context().get_parameter_source("seeds") is not ParameterSource.DEFAULT:
            raise click.UsageError(f"--seeds {seeds} and --seed {' --seed '.join(map(str, only_seeds))} both given: --seeds N "
                                   "trains seeds 0 .. N-1, --seed S only the seeds named; pass one of them")
        cfg = _train_config(preset, config_file)
        if steps is not None:
            cfg.steps = steps
        summary = run_ablation(data, out, cfg, seeds=sorted(set(only_seeds)) or range(seeds), variants=variants or None, progress=not quiet)
    warning = settings_warning(summary.get("settings") or {})
    if warning:
        click.echo(warning, err=True)
    click.echo(ablation_table(summary))


@main.command("predict")
@click.argument("video", type=click.Path(dir_okay=False, exists=True, path_type=Path))
@click.option("--checkpoint", default=None, type=click.Path(exists=True, path_type=Path), help="Run directory [default: the shipped demo model].")
@click.option("--out", "out", required=True, type=click.Path(dir_okay=False, path_type=Path), help="Output .npz (or .json).")
@click.option("--hand", "hand_file", default=None, type=click.Path(dir_okay=False, exists=True, path_type=Path),
              help="Your hand's description (mtnet hand export): a checkpoint trained for another hand is refused [default: no check].")
@friendly_errors
def predict_cmd(video, checkpoint, out, hand_file):
    """Per-frame forces, contact states and per-finger maxima of a video.

    The video is resampled to the training data's 30 Hz (nearest frame in
    time), one output row per 30 Hz frame; the first K-1 rows have no window
    (NaN, or null in .json). The .npz holds forces (T, N, 3) N, contact_prob
    (T, S), contact (T, S), finger_max (T, F) N, predicted (T,), timestamps
    (T,) s, source_frame (T,) and meta (JSON); the .json the same but the
    forces. docs/model.md, "Predicting a video file", has the details.
    """
    from mtnet.predict import Predictor, check_output_path, predict_video_file

    from mtnet.hand.description import HandDescription

    check_output_path(out)  # before the model loads and the video decodes
    hand = HandDescription.load(hand_file) if hand_file else None
    result = predict_video_file(Predictor(checkpoint, hand=hand), video, out)
    for warning in result["warnings"]:
        click.echo(f"warning: {warning}", err=True)
    r = result["resampled"]
    rate = f", resampled from {r['source_frames']} at {r['from_fps']:g} fps to 30 Hz" if r else ""
    click.echo(f"{result['frames']} frames{rate} ({result['predicted']} predicted) -> {out}")


def _preflight(preflight, settings) -> None:
    """The server's start-up checks, now, as one clear line each (not the
    traceback they would be inside uvicorn's start-up)."""
    from server.app import DataDirInUse

    try:
        preflight(settings)
    except DataDirInUse as exc:
        raise click.ClickException(str(exc)) from None
    _check_port(settings.host, settings.port)


def _check_port(host: str, port: int) -> None:
    """Refuse a port another process listens on, before the URLs are printed
    (they would lead to that process) and in one line, not uvicorn's errno.
    Bound as uvicorn binds it (SO_REUSEADDR), then let go at once."""
    import errno
    import socket

    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as exc:
        raise click.ClickException(f"--host {host}: not an address of this machine ({exc.strerror})") from None
    family, kind, proto, _, address = infos[0]
    with socket.socket(family, kind, proto) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(address)
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                raise click.ClickException(f"port {port} on {host} is in use (another mtnet server or demo?): stop it, or choose "
                                           f"another with --port N (for make demo: MTNET_PORT=N make demo)") from None
            raise click.ClickException(f"cannot listen on {host}:{port} ({exc.strerror})") from None


@main.command("serve")
@click.option("--host", default=None, help="Interface to bind [default: MTNET_HOST, or 127.0.0.1]; anything but loopback needs --token.")
@click.option("--port", default=None, type=int, help="Port [default: MTNET_PORT, or 8000].")
@click.option("--token", default=None, help="Bearer token every route then requires [default: MTNET_TOKEN, or none].")
@click.option("--data-dir", default=None, type=click.Path(file_okay=False, path_type=Path), help="Uploads, results and the job database [default: MTNET_DATA_DIR, or ./server-data].")
@click.option("--checkpoint", default=None, type=click.Path(exists=True, path_type=Path), help="MTNet run directory [default: the shipped demo model].")
@click.option("--workers", default=None, type=int, help="Video jobs at the same time [default: MTNET_WORKERS, or 1].")
@click.option("--config", "config_file", default=None, type=click.Path(dir_okay=False, exists=True, path_type=Path), help="Settings file of MTNET_NAME=value lines.")
@click.option("--log-level", default="info", show_default=True, type=click.Choice(["critical", "error", "warning", "info", "debug"]))
@friendly_errors
def serve_cmd(host, port, token, data_dir, checkpoint, workers, config_file, log_level):
    """The inference server: REST API, video jobs, live stream (see docs at /docs)."""
    # imported here: the library never imports the server at import time
    try:
        import uvicorn  # noqa: F401 - a missing dependency is told here; _run_server runs it

        from server.app import create_app, preflight
        from server.settings import load_settings, url_host
    except ImportError as exc:
        raise click.ClickException(f"the server needs its dependencies ({exc.name} is missing): pip install -e .") from None
    settings = load_settings(config_file, host=host, port=port, token=token, data_dir=data_dir, checkpoint=checkpoint, workers=workers)
    _preflight(preflight, settings)
    app = create_app(settings)
    click.echo(f"Mirror Touch server on http://{url_host(settings.host)}:{settings.port} (docs at /docs, data in {settings.data_dir})", err=True)
    _run_server(app, settings, log_level)


def _run_server(app, settings, log_level: str) -> None:
    import uvicorn

    uvicorn.run(app, host=settings.host, port=settings.port, log_level=log_level, ws="websockets-sansio", ws_per_message_deflate=False,
                timeout_graceful_shutdown=settings.shutdown_grace_s)


@main.command("demo")
# No option defaults here: unset, the server's settings decide (MTNET_HOST, MTNET_TOKEN, ... then
# the defaults), as for `mtnet serve`; the container configures the demo that way.
@click.option("--host", default=None, help="Interface to bind [default: MTNET_HOST, or 127.0.0.1]; off loopback a token is made (or give --token).")
@click.option("--port", default=None, type=int, help="Port [default: MTNET_PORT, or 8000].")
@click.option("--token", default=None, help="Access token [default: MTNET_TOKEN; else none on loopback, and off loopback one kept in DATA/demo-token].")
@click.option("--data-dir", default=None, type=click.Path(file_okay=False, path_type=Path), help="Uploads, results and the job database [default: MTNET_DATA_DIR, or ./server-data].")
@click.option("--checkpoint", default=None, type=click.Path(exists=True, path_type=Path), help="MTNet run directory [default: the shipped demo model].")
@click.option("--open/--no-browser", "open_browser", default=None, help="Open the page in a browser [default: only when a display is present].")
@click.option("--log-level", default="warning", show_default=True, type=click.Choice(["critical", "error", "warning", "info", "debug"]))
@friendly_errors
def demo_cmd(host, port, token, data_dir, checkpoint, open_browser, log_level):
    """The browser demo: the server with the shipped model and sample clips; prints the URL."""
    try:
        import uvicorn  # noqa: F401 - a missing dependency is told here; _run_server runs it

        from server.app import create_app, preflight
        from server.demo import demo_token, demo_urls
        from server.settings import is_loopback, load_settings
    except ImportError as exc:
        raise click.ClickException(f"the demo needs the server's dependencies ({exc.name} is missing): pip install -e .") from None
    settings = load_settings(None, host=host, port=port, token=token, data_dir=data_dir, checkpoint=checkpoint)
    if settings.token is None and not is_loopback(settings.host):
        # the same token after a restart: shared links keep working
        settings = settings.model_copy(update={"token": demo_token(settings.data_dir)})
    _preflight(preflight, settings)
    app = create_app(settings)
    urls = demo_urls(settings.host, settings.port, settings.token, settings.public_url)
    click.echo("Mirror Touch demo", err=True)
    for label, url in urls:
        click.echo(f"  {label}: {url}", err=True)
    click.echo("  (Ctrl+C stops it)", err=True)
    if open_browser is None:
        open_browser = bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("darwin", "win32")
    if open_browser:
        import threading
        import webbrowser

        threading.Timer(2.0, webbrowser.open, (urls[0][1],)).start()
    # no permessage-deflate: the 3D view's frames and the stream's JPEGs do not shrink, and
    # (de)compressing them cost the server a quarter of its event loop (benchmarks/bench_viewer.py)
    _run_server(app, settings, log_level)


# --------------------------------------------------------------------- hand
@main.group()
def hand() -> None:
    """Inspect and export hand descriptions."""


@hand.command("export")
@click.argument("path", type=click.Path(dir_okay=False, path_type=Path))
@friendly_errors
def hand_export(path):
    """Write the built-in robot hand's description to PATH (JSON), to edit."""
    from mtnet.hand.robot import default_robot_hand

    default_robot_hand().save(path)
    click.echo(str(path))


@hand.command("info")
@click.argument("path", required=False, type=click.Path(dir_okay=False, exists=True, path_type=Path))
@friendly_errors
def hand_info(path):
    """Validate a hand description and print its counts [default: built-in hand]."""
    from mtnet.hand.description import HandDescription
    from mtnet.hand.robot import default_robot_hand

    h = HandDescription.load(path) if path else default_robot_hand()
    click.echo(f"{h.name}: {h.n_taxels} taxels, {h.n_sensors} sensors, {h.n_fingers} fingers, {h.n_joints} joints (identity {h.identity()})")
    for i, s in enumerate(h.sensors):
        click.echo(f"  S{i:<3}{s.name:<20}{s.finger:<10}{len(h.sensor_taxels(i)):>5} taxels")


if __name__ == "__main__":
    sys.exit(main())
