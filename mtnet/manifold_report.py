"""The paper's manifold analysis (its Fig. 3 and the similarity matrices of
its supplement): how a model's visual features ``Z_v`` and tactile features
``Z_t`` are organised at isolated touches, for a few models side by side.

A sample is a window whose last frame has exactly one sensor in contact (an
isolated touch, :func:`mtnet.manifold.isolated_touch_labels`), labelled by
that sensor. ``Z_v`` is the window's fused frame features, what the visual
prior reads; ``Z_t`` the tactile pathway's PointNet feature of that frame's
true forces. For each model:

* the silhouette coefficient of ``Z_v`` and of ``Z_t`` clustered by the
  touched sensor (euclidean, the distances t-SNE sees; cosine in the JSON);
* linear CKA between ``Z_v`` and ``Z_t`` over the same samples;
* t-SNE maps of each (scikit-learn) and the cosine similarity matrices
  (visual, tactile, visual against tactile) with the samples sorted by
  sensor, so a space clustered by sensor shows blocks on the diagonal.

Every model is scored on the same samples: the labels come from the true
forces alone, and at most ``per_sensor`` frames of each sensor are drawn with
a fixed seed. ``untrained`` adds the first model's architecture at the
initial weights its training began from (its config's seed): the paper's
"untrained MTNet".
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from mtnet.data import format as fmt
from mtnet.manifold import cosine_similarity_matrix, isolated_touch_labels, linear_cka, silhouette

UNTRAINED = "untrained"


@dataclass
class Samples:
    """Which frames every model is scored on: ``frames[i]`` of ``episodes[i]``,
    touched on sensor ``labels[i]`` alone, each frame with K-1 frames before it."""

    episodes: list[dict]
    frames: list[np.ndarray]
    labels: list[np.ndarray]

    @property
    def label(self) -> np.ndarray:
        return np.concatenate(self.labels)


def untrained_like(model, info: dict):
    """The model a run's training began from: its architecture initialised
    with its seed as :func:`mtnet.train.train` does, in eval mode."""
    from mtnet.hand.description import HandDescription
    from mtnet.models.mtnet import MTNet
    from mtnet.train import seed_everything

    seed = int((info.get("train_config") or {}).get("seed", 0))
    state = torch.random.get_rng_state()
    try:
        seed_everything(seed)
        fresh = MTNet(HandDescription.from_dict(info["hand"]), model.config)
    finally:
        torch.random.set_rng_state(state)  # the caller's own draws go on as before
    return fresh.eval()


def isolated_touch_samples(data, split: str, hand, k: int, episodes: int | None = None, per_sensor: int = 150, seed: int = 0) -> Samples:
    """At most ``per_sensor`` isolated-touch frames of each sensor over the
    split's first ``episodes`` (all by default), drawn with ``seed``."""
    from mtnet.metrics import DEFAULT_THRESHOLD, sensor_contact

    data = Path(data)
    manifest = fmt.read_manifest(data)
    chosen = [e for e in manifest["episodes"] if e["split"] == split][:episodes]
    if not chosen:
        raise fmt.empty_split(data, manifest, split)
    where, labels = [], []
    for i, e in enumerate(chosen):
        ep = fmt.read_episode(data / e["file"], fmt.hand_sizes(hand), frames=False)
        label = isolated_touch_labels(sensor_contact(ep.forces, hand.taxel_sensor, DEFAULT_THRESHOLD, hand.n_sensors))
        frames = np.flatnonzero(label[k - 1 :] >= 0) + k - 1  # a full window ends there
        where += [(i, int(t)) for t in frames]
        labels.append(label[frames])
    labels = np.concatenate(labels)
    rng = np.random.default_rng(seed)
    keep = np.concatenate([rng.permutation(np.flatnonzero(labels == s))[:per_sensor] for s in range(hand.n_sensors)]).astype(int)
    touched = np.unique(labels[keep])
    if len(touched) < 2:
        raise ValueError(f"{data}: {len(chosen)} episode(s) of split {split!r} hold isolated touches of {len(touched)} sensor(s); "
                         "clusters need at least 2 (score more episodes, or another split)")
    per_episode: dict[int, list[int]] = {}
    for j in sorted(keep.tolist()):
        per_episode.setdefault(where[j][0], []).append(j)
    return Samples([chosen[i] for i in per_episode], [np.array([where[j][1] for j in js]) for js in per_episode.values()],
                   [labels[js] for js in per_episode.values()])  # fmt: skip


@torch.no_grad()
def latents(model, data, hand, samples: Samples, progress: bool = True, name: str = "") -> tuple[np.ndarray, np.ndarray]:
    """``Z_v`` (M, D) and ``Z_t`` (M, D) of every sample, in the samples' order."""
    from tqdm import tqdm

    from mtnet.predict import preprocess

    cfg, k = model.config, model.config.k
    z_v, z_t = [], []
    for e, frames in tqdm(list(zip(samples.episodes, samples.frames)), desc=f"features {name}".strip(), unit="ep", disable=not progress):
        ep = fmt.read_episode(Path(data) / e["file"], fmt.hand_sizes(hand))
        needed = np.unique(np.concatenate([frames - d for d in range(k)]))  # every sample's window
        x = preprocess(ep.frames[needed], cfg.image_height, cfg.image_width)
        # in batches of 64 frames, as Predictor.features: a long recording's frames at once would hold
        # every layer's activations for all of them
        feats = torch.cat([model.encode_frames(x[i : i + 64]) for i in range(0, len(x), 64)])
        row = np.searchsorted(needed, np.stack([frames - k + 1 + d for d in range(k)], axis=1))  # (B, K), oldest first
        z_v.append(model.fuse(feats[torch.from_numpy(row)]).numpy())
        z_t.append(model.tactile(torch.as_tensor(ep.forces[frames], dtype=torch.float32)).numpy())
    return np.concatenate(z_v), np.concatenate(z_t)


def scores(z_v: np.ndarray, z_t: np.ndarray, label: np.ndarray) -> dict:
    """The figures of the paper's Fig. 3b for one model."""
    sv, st = silhouette(z_v, label), silhouette(z_t, label)
    return {
        "silhouette_visual": sv,
        "silhouette_tactile": st,
        "silhouette_gap": st - sv,  # the paper's "gap": how far the visual manifold is from the tactile one's order
        "cka": linear_cka(z_v, z_t),
        "silhouette_visual_cosine": silhouette(z_v, label, metric="cosine"),
        "silhouette_tactile_cosine": silhouette(z_t, label, metric="cosine"),
    }


def analyse(models: dict, data, hand, split: str = "test", episodes: int | None = None, per_sensor: int = 150, seed: int = 0,
            progress: bool = True) -> tuple[dict, dict]:  # fmt: skip
    """``models``: name -> (model, info, checkpoint path). Returns the result
    (JSON-ready) and each model's ``(Z_v, Z_t)`` for the figures."""
    from mtnet.checkpoint import checkpoint_identity
    from mtnet.evaluate import dataset_identity

    k = {m.config.k for m, _, _ in models.values()}
    if len(k) != 1:
        raise ValueError(f"the models read windows of different lengths ({sorted(k)} frames); compare models of one K")
    samples = isolated_touch_samples(data, split, hand, k.pop(), episodes, per_sensor, seed)
    label = samples.label
    features, rows = {}, {}
    for name, (model, info, path) in models.items():
        features[name] = latents(model, data, hand, samples, progress, name)
        # the untrained model is named by the run whose starting weights it is
        rows[name] = {**scores(*features[name], label), "model": checkpoint_identity(path, info),
                      "weights": "initial (the run's seed, before training)" if name == UNTRAINED else "trained"}  # fmt: skip
    counts = np.bincount(label, minlength=hand.n_sensors)
    result = {
        "split": split,
        "dataset": dataset_identity(data),
        "episodes_with_samples": len(samples.episodes),
        "samples": int(len(label)),
        "per_sensor_cap": per_sensor,
        "seed": seed,
        "samples_per_sensor": {n: int(c) for n, c in zip(hand.sensor_names, counts)},
        "models": rows,
    }
    return result, {"label": label, "features": features}


def markdown(result: dict) -> str:
    def cell(v):
        return "n/a" if v is None or not np.isfinite(v) else f"{v:.3f}"

    lines = [f"Manifold analysis, split `{result['split']}`: {result['samples']} isolated-touch frames "
             f"from {result['episodes_with_samples']} episodes (at most {result['per_sensor_cap']} per sensor)", "",
             "| model | silhouette Z_v | silhouette Z_t | gap (Z_t - Z_v) | CKA(Z_v, Z_t) |", "|---|---|---|---|---|"]  # fmt: skip
    for name, r in result["models"].items():
        lines.append(f"| {name} | {cell(r['silhouette_visual'])} | {cell(r['silhouette_tactile'])} | {cell(r['silhouette_gap'])} | {cell(r['cka'])} |")
    lines += ["", "Silhouette: euclidean, labels the touched sensor. Paper (its real data): the visual manifold's silhouette "
              "about 0.31 below the tactile one's untrained and 0.66 below without alignment; CKA of the full MTNet about 0.74, "
              "0.22 above the untrained and 0.55 above the unaligned model."]  # fmt: skip
    return "\n".join(lines) + "\n"


def tsne(x: np.ndarray, seed: int) -> np.ndarray:
    """A 2-D t-SNE map (scikit-learn; PCA initialisation, perplexity 30 or less
    for few samples), of standardised features so no dimension's scale rules."""
    from sklearn.manifold import TSNE

    x = (x - x.mean(0)) / np.where(x.std(0) > 0, x.std(0), 1.0)
    perplexity = float(min(30.0, max(2.0, (len(x) - 1) / 3)))
    return TSNE(n_components=2, perplexity=perplexity, init="pca", random_state=seed).fit_transform(x)


def _colours(n: int):
    import matplotlib

    cmap = matplotlib.colormaps["tab20" if n > 10 else "tab10"]
    return [cmap(i % cmap.N) for i in range(n)]


def tsne_figure(result: dict, arrays: dict, sensor_names: list[str], path: Path, seed: int = 0) -> Path:
    """The paper's Fig. 3a: a row per model, t-SNE of Z_v and of Z_t coloured by the touched sensor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtnet.viz.tactile_map import abbreviate_sensor_names

    names, label = list(arrays["features"]), arrays["label"]
    colours, short = _colours(len(sensor_names)), abbreviate_sensor_names(sensor_names)
    fig, axes = plt.subplots(len(names), 2, figsize=(8.4, 3.9 * len(names)), squeeze=False)
    for r, name in enumerate(names):
        row = result["models"][name]
        for c, (z, what, sil) in enumerate(zip(arrays["features"][name], ("visual Z_v", "tactile Z_t"),
                                               (row["silhouette_visual"], row["silhouette_tactile"]))):  # fmt: skip
            ax, xy = axes[r, c], tsne(z, seed)
            for s in np.unique(label):
                m = label == s
                ax.scatter(xy[m, 0], xy[m, 1], s=7, color=colours[s], label=short[s], linewidths=0)
            ax.set_title(f"{name}: {what}  (silhouette {sil:.2f})", fontsize=10)
            ax.set_xticks([]), ax.set_yticks([])
        axes[r, 1].text(1.02, 0.5, f"CKA {row['cka']:.2f}", transform=axes[r, 1].transAxes, rotation=90, va="center", fontsize=10)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(11, len(labels)), fontsize=8, markerscale=2, frameon=False)
    fig.suptitle(f"t-SNE of the features at isolated touches ({result['samples']} frames, split {result['split']}), "
                 "coloured by the touched sensor", fontsize=11)  # fmt: skip
    fig.tight_layout(rect=(0, 0.04, 1, 0.97))
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def similarity_figure(result: dict, arrays: dict, sensor_names: list[str], path: Path) -> Path:
    """Cosine similarity matrices (visual, tactile, visual against tactile) of
    each model, the samples sorted by sensor: blocks on the diagonal are clusters."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mtnet.viz.tactile_map import abbreviate_sensor_names

    names, label = list(arrays["features"]), arrays["label"]
    order = np.argsort(label, kind="stable")
    bounds = np.flatnonzero(np.diff(label[order])) + 0.5
    centres = [np.flatnonzero(label[order] == s).mean() for s in np.unique(label)]
    short = abbreviate_sensor_names(sensor_names)
    fig, axes = plt.subplots(len(names), 3, figsize=(11, 3.7 * len(names)), squeeze=False)
    for r, name in enumerate(names):
        z_v, z_t = (z[order] for z in arrays["features"][name])
        for c, (mat, what) in enumerate(((cosine_similarity_matrix(z_v), "Z_v with Z_v"), (cosine_similarity_matrix(z_t), "Z_t with Z_t"),
                                         (cosine_similarity_matrix(z_v, z_t), "Z_v (rows) with Z_t"))):  # fmt: skip
            ax = axes[r, c]
            # antialiased: a matrix of a few thousand samples is drawn smaller than its size, averaged not aliased
            im = ax.imshow(mat, vmin=-1, vmax=1, cmap="RdBu_r", interpolation="antialiased")
            for b in bounds:
                ax.axhline(b, color="k", lw=0.3), ax.axvline(b, color="k", lw=0.3)
            ax.set_xticks(centres, [short[s] for s in np.unique(label)], fontsize=6, rotation=90)
            ax.set_yticks(centres, [short[s] for s in np.unique(label)], fontsize=6)
            ax.set_title(what, fontsize=10)
        axes[r, 0].set_ylabel(name, fontsize=11)  # the row's model; the titles say which matrix
        fig.colorbar(im, ax=axes[r, :].tolist(), shrink=0.8, label="cosine similarity")
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return path


def scores_figure(result: dict, path: Path) -> Path:
    """The paper's Fig. 3b: silhouettes of Z_v and Z_t and their CKA, per model."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(result["models"])
    x = np.arange(len(names))
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.4))
    for i, (key, what) in enumerate((("silhouette_visual", "Z_v"), ("silhouette_tactile", "Z_t"))):
        a.bar(x + (i - 0.5) * 0.38, [result["models"][n][key] for n in names], 0.38, label=what)
    a.axhline(0, color="k", lw=0.6)
    a.set_xticks(x, names), a.set_ylabel("silhouette (euclidean)"), a.legend(fontsize=8), a.set_title("clusters by touched sensor", fontsize=10)
    b.bar(x, [result["models"][n]["cka"] for n in names], 0.5, color="tab:green")
    b.set_xticks(x, names), b.set_ylim(0, 1), b.set_ylabel("linear CKA(Z_v, Z_t)"), b.set_title("visual against tactile", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(result: dict, arrays: dict, sensor_names: list[str], out: Path, seed: int = 0) -> list[Path]:
    """OUT/manifold.json and .md first, then the three figures."""
    from mtnet.evaluate import json_safe
    from mtnet.io import atomic_write_text

    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "manifold.json", json.dumps(json_safe(result), indent=1))
    atomic_write_text(out / "manifold.md", markdown(result))
    return [tsne_figure(result, arrays, sensor_names, out / "manifold_tsne.png", seed),
            similarity_figure(result, arrays, sensor_names, out / "manifold_similarity.png"),
            scores_figure(result, out / "manifold_scores.png")]  # fmt: skip
