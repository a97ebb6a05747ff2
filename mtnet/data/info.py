"""Summaries of a dataset: counts, splits and contact statistics per sensor.

Everything comes from the manifest (each episode's statistics are recorded
when it is written), so ``mtnet data info`` is instant even on a full dataset.
Of an unfinished dataset (an interrupted ``mtnet data generate`` saves its
manifest only now and then) the files the manifest does not yet count are
looked for on disk, and only their small ``meta`` arrays are read.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mtnet.data import format as fmt
from mtnet.data.generate import generator_settings, generator_version
from mtnet.io import disk_bytes


def dataset_info(root: str | Path) -> dict:
    root = Path(root)
    manifest = fmt.read_manifest(root)
    hand = manifest.get("hand")
    if not isinstance(hand, dict) or any(k not in hand for k in ("taxels", "sensors", "fingers", "identity")):
        raise fmt.DatasetFormatError(
            f"{root / fmt.MANIFEST}: its 'hand' (taxels, sensors, fingers, identity) is missing or incomplete; the manifest is "
            f"damaged: correct it from {fmt.HAND_FILE}, or make the dataset again"
        )
    if (root / fmt.HAND_FILE).is_file():  # the hand file is what the readers use: its counts, not the manifest's copy
        described = fmt.load_hand(root)
        fmt.check_manifest_hand(root, manifest, described.identity())
        hand = {**hand, "taxels": described.n_taxels, "sensors": described.n_sensors, "fingers": described.n_fingers,
                "sensor_names": list(described.sensor_names)}
    episodes = [_on_disk(root, e, "vt") for e in manifest["episodes"]]
    for i, e in enumerate(episodes):
        _check_entry(root, i, e, hand["sensors"])
    sequences = [_on_disk(root, s, "human") for s in manifest.get("hand_sequences", [])]
    missing = [e["id"] for e in episodes if "frames" not in e]
    missing_sequences = [s["id"] for s in sequences if "frames" not in s]
    # files the manifest counts as written but that are not there (deleted, or a
    # copy of the dataset left them out): readers would fail on them
    absent = [e["file"] for e in episodes + sequences if "frames" in e and not (root / e["file"]).is_file()]
    absent += [s["truth"] for s in sequences if "frames" in s and s.get("truth") and not (root / s["truth"]).is_file()]
    if sequences and manifest.get("complete") and not (root / fmt.PAIRS_FILE).is_file():
        absent.append(fmt.PAIRS_FILE)
    if not (root / fmt.HAND_FILE).is_file():
        absent.insert(0, fmt.HAND_FILE)
    imported = sum(_imported(manifest, e) for e in episodes)
    leftovers = fmt.leftover_temp_files(root)
    info = {
        "path": str(root),
        "rendering": rendering(manifest),
        "format_version": manifest["version"],
        # which generator made the synthetic episodes (docs/data-format.md: version 2 changed the torus's dual touch)
        "generator_version": generator_version(manifest) if manifest.get("source") == "synthetic" else None,
        "source": manifest.get("source"),
        # episodes by where they came from: a synthetic dataset may have recordings imported into it
        "sources": {"synthetic": len(episodes) - imported, "imported": imported},
        "complete": bool(manifest.get("complete")) and not missing and not missing_sequences and not absent,
        "episodes": len(episodes),
        "frames": int(sum(e.get("frames", 0) for e in episodes)),
        "taxels": hand["taxels"],
        "sensors": hand["sensors"],
        "fingers": hand["fingers"],
        "hand_identity": hand["identity"],
        "image": manifest.get("image"),
        "fps": manifest.get("fps", 30),
        "splits": {},
        "objects": {},
        "hand_sequences": len(sequences),
        "hand_frames": int(sum(s.get("frames", 0) for s in sequences)),
        "pairs": int(sum(s.get("pairs", 0) for s in sequences)),
        "unfinished_episodes": len(missing),
        "unfinished_hand_sequences": len(missing_sequences),
        "missing_files": absent,
        # temporary files of writes cut short (a kill -9): readers ignore them; the next generate or import removes them
        "leftover_temp_files": {"count": len(leftovers), "bytes": sum(disk_bytes(p) for p in leftovers)},
    }
    for split in fmt.SPLITS:
        chosen = [e for e in episodes if e["split"] == split]
        info["splits"][split] = {
            "episodes": len(chosen),
            "frames": int(sum(e.get("frames", 0) for e in chosen)),
            "unseen_object_episodes": sum(bool(e.get("unseen_object")) for e in chosen),
            "hand_sequences": sum(s["split"] == split for s in sequences),
        }
        info[f"{split}_episodes"] = len(chosen)
    for e in episodes:
        counts = info["objects"].setdefault(e["object"], {s: 0 for s in fmt.SPLITS})
        counts[e["split"]] += 1

    names = hand.get("sensor_names") or [f"S{i}" for i in range(hand["sensors"])]
    done = [e for e in episodes if e.get("stats") is not None]
    if done:
        contact = np.array([e["stats"]["contact_frames"] for e in done], dtype=float)
        onsets = np.array([e["stats"]["onsets"] for e in done], dtype=float)
        peak = np.array([e["stats"]["max_force"] for e in done], dtype=float)
        frames = max(1, sum(e["frames"] for e in done))
        info["contact_fraction"] = float((np.array([np.any(np.array(e["stats"]["contact_frames"]) > 0) for e in done])).mean())
        info["sensor_stats"] = [
            {
                "sensor": names[s],
                "contact_frame_fraction": round(float(contact[:, s].sum() / frames), 4),
                "episodes_touched": int((contact[:, s] > 0).sum()),
                "onsets": int(onsets[:, s].sum()),
                "max_force_n": round(float(peak[:, s].max()), 3),
            }
            for s in range(hand["sensors"])
        ]
    return info


def _check_entry(root: Path, index: int, entry: dict, sensors: int) -> None:
    """The summary keys an episode entry must hold for these statistics (a
    KeyError or TypeError traceback was the alternative)."""
    where = f"{root / fmt.MANIFEST}: episodes[{index}] (id {entry['id']})"
    if not isinstance(entry.get("object"), str):
        raise fmt.DatasetFormatError(f"{where} has 'object' {entry.get('object')!r}, not an object's name (an imported "
                                     "recording's is \"unknown\"); the manifest is damaged: correct it, or make the dataset again")
    stats = entry.get("stats")
    if stats is None:
        return  # not written yet (counted as unfinished), or its file unreadable: left out of the statistics
    keys = ("contact_frames", "onsets", "max_force")
    if not isinstance(stats, dict) or any(not isinstance(stats.get(k), list) or len(stats[k]) != sensors for k in keys):
        raise fmt.DatasetFormatError(f"{where} has 'stats' {str(stats)[:80]}, not lists of {sensors} values (one a sensor) "
                                     f"under {', '.join(keys)}; the manifest is damaged: correct it, or make the dataset again")


def _imported(manifest: dict, entry: dict) -> bool:
    return entry.get("source", manifest.get("source")) == "imported"


def _on_disk(root: Path, entry: dict, kind: str) -> dict:
    """``entry`` with ``frames`` (and ``stats`` or ``pairs``) filled in from its
    file when the manifest was saved before the file was written; unchanged
    when the file is not there (or not whole): still unfinished."""
    if "frames" in entry and (kind != "vt" or entry.get("stats") is not None):
        return entry
    found = dict(entry)
    return found if fmt.fill_from_file(root, found, kind) else entry


def rendering(manifest: dict) -> dict | None:
    """How a synthetic dataset's frames were rendered (None for imported
    recordings): shadows on or off, multisamples per pixel. Manifests made
    before a setting existed were made with its old value."""
    if manifest.get("source") != "synthetic":
        return None
    generator = generator_settings(manifest)
    return {"shadows": bool(generator["shadows"]), "antialias": int(generator["antialias"])}


def _rendering_words(r: dict | None, sources: dict | None = None) -> str:
    if r is None or (sources and not sources["synthetic"]):
        return ""
    words = (f"anti-aliased ({r['antialias']} samples a pixel)" if r["antialias"] else "aliased") + (", shadows" if r["shadows"] else "")
    # the setting is the generator's: it says nothing of imported recordings
    return f", synthetic episodes {words}" if sources and sources["imported"] else f", {words}"


def _source_words(info: dict) -> str:
    """``synthetic``, ``imported``, or the mix, e.g. ``10 synthetic + 5 imported``."""
    sources = info.get("sources") or {}
    synthetic, imported = sources.get("synthetic", 0), sources.get("imported", 0)
    if synthetic and imported:
        return f"{synthetic} synthetic + {imported} imported"
    return "imported" if imported else str(info["source"])


def _unfinished_words(info: dict) -> str:
    parts = []
    if info["unfinished_episodes"]:
        parts.append(f"{info['unfinished_episodes']} of {_count(info['episodes'], 'episode')} unfinished")
    if info.get("unfinished_hand_sequences"):
        parts.append(f"{info['unfinished_hand_sequences']} of {_count(info['hand_sequences'], 'human sequence')} unfinished")
    absent = info.get("missing_files") or []
    if absent:
        shown = ", ".join(absent[:3]) + (f" and {len(absent) - 3} more" if len(absent) > 3 else "")
        parts.append(f"{_count(len(absent), 'listed file')} missing: {shown}")
    return ", INCOMPLETE: " + ("; ".join(parts) if parts else "every file written, the run not finished")


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'' if n == 1 else 's'}"


def format_info(info: dict) -> str:
    lines = [
        f"dataset      {info['path']}  (file format v{info['format_version']}, {_source_words(info)}"
        + (f"; generator v{info['generator_version']}" if info.get("generator_version") and info["sources"]["synthetic"] else "")
        + ("" if info["complete"] else _unfinished_words(info)) + ")",
        f"hand         {info['taxels']} taxels, {info['sensors']} sensors, {info['fingers']} fingers  (identity {info['hand_identity']})",
        f"VT           {_count(info['episodes'], 'episode')}, {_count(info['frames'], 'frame')}"
        + (f", {info['image']['width']}x{info['image']['height']} at {info['fps']} Hz" if info.get("image") else "")
        + _rendering_words(info.get("rendering"), info.get("sources")),
        f"Hand         {_count(info['hand_sequences'], 'human sequence')}, {_count(info['hand_frames'], 'frame')}, {_count(info['pairs'], 'frame pair')}",
        "splits       " + "   ".join(f"{k}: {v['episodes']} ep / {v['frames']} fr ({v['unseen_object_episodes']} unseen-object, {v['hand_sequences']} human)" for k, v in info["splits"].items()),
        "objects      " + ", ".join(f"{k} {sum(v.values())}" + (" (test only)" if v["train"] == v["val"] == 0 and v["test"] else "") for k, v in sorted(info["objects"].items())),
    ]
    left = info.get("leftover_temp_files") or {}
    if left.get("count"):
        lines.append(f"leftovers    {_count(left['count'], 'temporary file')} ({left['bytes'] / 1e6:.1f} MB) of writes cut short (a killed run); "
                     "readers ignore them, and the next `mtnet data generate` or `mtnet data import` into it removes them")
    if "sensor_stats" in info:
        lines.append(f"contact      {info['contact_fraction']:.0%} of episodes have contact")
        lines.append(f"  {'sensor':<18}{'contact frames':>15}{'episodes':>10}{'onsets':>8}{'max N':>8}")
        for s in info["sensor_stats"]:
            lines.append(f"  {s['sensor']:<18}{s['contact_frame_fraction']:>15.1%}{s['episodes_touched']:>10}{s['onsets']:>8}{s['max_force_n']:>8.2f}")
    return "\n".join(lines)
