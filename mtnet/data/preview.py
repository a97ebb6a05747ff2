"""A visual preview of a dataset: a contact sheet and short MP4s.

:func:`write_preview` writes, into ``root/preview`` by default:

* ``contact_sheet.png``: one row per chosen VT episode (episodes with contact
  on different objects, an unseen-object test episode among them when the
  dataset has one) and per chosen human sequence. Each row shows about six
  frames sampled around the contacts, every frame beside the tactile map of
  its robot frame (for a human frame: the robot frame it is paired with), the
  frame index and the sensors in contact in the captions.
* ``episode_XXXXX.mp4``: one VT episode, each camera frame upscaled 3x beside
  its tactile map, over a strip of the per-finger largest taxel force
  (current value as a bar, the whole episode as a trace with a cursor).
* ``sequence_XXXXX.mp4`` (datasets with human sequences): the human frame,
  its paired robot frame and that frame's tactile map side by side.

Videos are H.264 (libx264, yuv420p, 30 fps, even sizes, ``faststart``), so
browsers play them. The tactile maps come from :mod:`mtnet.viz`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from mtnet.data import format as fmt
from mtnet.hand.description import HandDescription
from mtnet.io import atomic_path, remove_files, stale_temp_files
from mtnet.viz.tactile_map import (
    BACKGROUND,
    DEFAULT_MAX_FORCE,
    HIGHLIGHT,
    LABEL,
    OUTLINE,
    TEXT,
    DEFAULT_CMAP,
    TactileMapRenderer,
    cached_layout,
    colormap_lut,
    draw_tactile_map,
    finger_max_force,
    force_magnitude,
    put_text,
    sensor_max_force,
)

FPS = 30
#: Square-root colour scale: contact patches are a few taxels with a steep
#: force profile, and a light touch stays visible next to the peak.
PREVIEW_GAMMA = 0.5
FRAMES_PER_ROW = 6
VIDEO_UPSCALE = 3
SHEET_FRAME_HEIGHT = 240  # camera frames on the contact sheet, pixels (2x the default 120)
CONTACT_SHEET = "contact_sheet.png"
# the preview's own files, whose atomic writes a killed preview may leave half-written beside them
_PREVIEW_FILES = re.compile(rf"{re.escape(CONTACT_SHEET)}|(episode|sequence)_\d+\.mp4")
NICE_FORCES = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.8, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0, 15.0, 20.0, 30.0, 50.0, 100.0)


# ----------------------------------------------------------------------- choosing
@dataclass
class _Row:
    """One contact-sheet row / video: a VT episode, or a human sequence with its episode."""

    kind: str  # "vt" or "human"
    item: dict  # manifest entry
    robot: fmt.Episode  # the VT episode (for a human row: the reproduced one)
    human: fmt.Episode | None = None

    @property
    def domain(self) -> str:
        return "robot" if self.kind == "vt" else "human"

    def robot_index(self) -> np.ndarray:
        """(T_shown,) robot frame shown at each frame of this row's own
        timeline (-1 where a human frame has no pair)."""
        if self.human is None:
            return np.arange(self.robot.n_frames)
        out = np.full(self.human.n_frames, -1, dtype=np.int64)
        pairs = np.asarray(self.human.pairs, dtype=np.int64).reshape(-1, 2)
        ok = (pairs[:, 0] >= 0) & (pairs[:, 0] < len(out)) & (pairs[:, 1] >= 0) & (pairs[:, 1] < self.robot.n_frames)
        out[pairs[ok, 0]] = pairs[ok, 1]
        return out

    def frames(self) -> np.ndarray:
        return (self.human if self.human is not None else self.robot).frames


def _contact_frames(root: Path, item: dict, hand: HandDescription, bad: dict[str, str] | None = None) -> int:
    """The episode's contact frames (from its manifest entry, else its file);
    -1 for a file that cannot be read (why, by its file, into ``bad``)."""
    stats = item.get("stats") or {}
    if "contact_frames" in stats:
        return int(sum(stats["contact_frames"]))
    try:
        ep = fmt.read_episode(root / item["file"], fmt.hand_sizes(hand), frames=False)
    except fmt.DatasetFormatError as exc:
        if bad is not None:
            bad[item["file"]] = str(exc)
        return -1
    item.setdefault("stats", {})["contact_frames"] = ep.contact.sum(0).astype(int).tolist()
    item["stats"].setdefault("max_force", finger_max_force(hand, ep.forces).max(0).tolist())
    return int(ep.contact.sum())


def choose_episodes(root: Path, manifest: dict, hand: HandDescription, n: int, bad: dict[str, str] | None = None) -> list[dict]:
    """Up to ``n`` episodes for the sheet: with contact first, on different
    objects, one unseen-object test episode among them if there is one.
    Files listed in ``bad`` (file -> why) are passed over, and those found
    unreadable are added to it."""
    bad = {} if bad is None else bad
    items = [e for e in manifest.get("episodes", []) if (root / e["file"]).exists() and e["file"] not in bad]
    touched = {e["id"]: _contact_frames(root, e, hand, bad) for e in items}
    items = [e for e in items if touched[e["id"]] >= 0]  # unreadable files are left out
    chosen: list[dict] = []
    unseen = [e for e in items if e.get("unseen_object") and e.get("split") == "test"]
    if unseen and n > 0:
        chosen.append(max(unseen, key=lambda e: (touched[e["id"]] > 0, touched[e["id"]])))
    while len(chosen) < min(n, len(items)):
        objects = {e.get("object") for e in chosen}
        splits = {e.get("split") for e in chosen}
        rest = [e for e in items if e not in chosen]
        best = max(
            rest,
            key=lambda e: (touched[e["id"]] > 0, e.get("object") not in objects, e.get("split") not in splits, touched[e["id"]], -e["id"]),
        )
        chosen.append(best)
    return sorted(chosen, key=lambda e: e["id"])


def choose_sequences(root: Path, manifest: dict, hand: HandDescription, n: int, bad: dict[str, str] | None = None) -> list[dict]:
    """Up to ``n`` human sequences, of episodes with contact and on different
    objects first; as :func:`choose_episodes`, passing over ``bad`` files
    (the sequence's or its episode's)."""
    bad = {} if bad is None else bad
    seqs = [s for s in manifest.get("hand_sequences", []) if (root / s["file"]).exists() and s["file"] not in bad]
    by_id = {e["id"]: e for e in manifest.get("episodes", [])}
    seqs = [s for s in seqs if s.get("episode") in by_id and (root / by_id[s["episode"]]["file"]).exists() and by_id[s["episode"]]["file"] not in bad]
    chosen: list[dict] = []
    while len(chosen) < min(n, len(seqs)):
        objects = {by_id[s["episode"]].get("object") for s in chosen}
        rest = [s for s in seqs if s not in chosen]
        chosen.append(
            max(rest, key=lambda s: (_contact_frames(root, by_id[s["episode"]], hand, bad) > 0, by_id[s["episode"]].get("object") not in objects, -s["id"]))
        )
    return sorted(chosen, key=lambda s: s["id"])


def sample_frames(contact: np.ndarray, weight: np.ndarray, k: int = FRAMES_PER_ROW) -> np.ndarray:
    """``k`` sorted distinct frame indices that show the contacts.

    ``contact`` (T, S) bool per sensor (or (T,) any sensor), ``weight`` of
    the same shape, e.g. each sensor's largest taxel force. Picks: a frame
    just before the first contact and one just after the last (where the
    episode has them), the frame of the largest force, each touched sensor's
    frame of largest force, then contact frames spread out in time; evenly
    over the episode when nothing touches.
    """
    contact = np.asarray(contact, dtype=bool)
    weight = np.asarray(weight, dtype=np.float64)
    if contact.ndim == 1:
        contact, weight = contact[:, None], weight[:, None]
    t = len(contact)
    k = min(k, t)
    if k <= 0:
        return np.zeros(0, dtype=np.int64)
    any_on = contact.any(1)
    on = np.flatnonzero(any_on)
    if len(on) == 0:
        return np.unique(np.round(np.linspace(0, t - 1, k)).astype(np.int64))
    margin = max(2, int(round(0.1 * (on[-1] - on[0] + 1))))
    picks: list[int] = []
    if k >= 4:  # context: before the first touch, after the last release
        if on[0] > 0:
            picks.append(max(0, int(on[0]) - margin))
        if on[-1] < t - 1:
            picks.append(min(t - 1, int(on[-1]) + margin))
    masked = np.where(contact, weight, -np.inf)
    wanted = [int(np.argmax(masked.max(1)))]
    touched = np.flatnonzero(contact.any(0))
    for s in touched[np.argsort(-masked.max(0)[touched], kind="stable")]:
        wanted.append(int(np.argmax(masked[:, s])))
    for f in wanted:
        if len(picks) >= k:
            break
        if f not in picks:
            picks.append(f)
    # spread the rest over the contact frames (farthest from what is picked),
    # then over the span around them, then anywhere
    a, b = max(0, int(on[0]) - margin), min(t - 1, int(on[-1]) + margin)
    for pool in (on, np.arange(a, b + 1), np.arange(t)):
        while len(picks) < k:
            free = np.setdiff1d(pool, picks)
            if len(free) == 0:
                break
            dist = np.abs(free[:, None] - np.asarray(picks)[None, :]).min(1)
            picks.append(int(free[np.argmax(dist)]))
    return np.array(sorted(picks), dtype=np.int64)


def robust_peak(episodes: list[fmt.Episode], percentile: float = 95.0) -> float:
    """The ``percentile`` of the per-frame largest taxel force over the frames
    in contact (every frame where none is), so one spike does not dim the rest."""
    touching, every = [], []
    for ep in episodes:
        peak = force_magnitude(ep.forces).max(1) if ep.forces.size else np.zeros(0)
        every.append(peak)
        touching.append(peak[ep.contact.any(1)])
    values = np.concatenate(touching) if sum(map(len, touching)) else np.concatenate(every or [np.zeros(0)])
    return float(np.percentile(values, percentile)) if len(values) else 0.0


def nice_max_force(peak: float) -> float:
    """A round top of the colour scale at or above ``peak`` newtons."""
    if not peak > 0:
        return DEFAULT_MAX_FORCE
    for v in NICE_FORCES:
        if v >= peak * 0.999:
            return v
    return float(np.ceil(peak))


def _sensor_list(labels: list[str], contact: np.ndarray | None, limit: int = 6) -> str:
    if contact is None:
        return "no paired robot frame"
    on = [labels[s] for s in np.flatnonzero(contact)]
    if not on:
        return "no contact"
    if len(on) > limit:
        on = on[:limit] + [f"+{len(on) - limit}"]
    return "contact: " + ", ".join(on)


# ----------------------------------------------------------------------- the sheet
def _row_title(row: _Row) -> str:
    e = row.robot.meta
    obj = e.get("object", "?")
    unseen = " (unseen object)" if e.get("unseen_object") else ""
    if row.kind == "vt":
        return f"VT episode {row.item['id']}  |  object: {obj}{unseen}  |  split: {e.get('split', '?')}  |  domain: robot (VT dataset)"
    return (
        f"Human sequence {row.item['id']}  |  reproduces VT episode {row.human.meta.get('episode', row.item.get('episode'))}  |  "
        f"object: {obj}{unseen}  |  split: {row.human.meta.get('split', '?')}  |  domain: human (Hand dataset); "
        "maps show the paired robot frame's forces"
    )


def _write_contact_sheet(path: Path, rows: list[_Row], hand: HandDescription, manifest: dict, max_force: float) -> None:
    import textwrap

    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import Normalize, PowerNorm
    from matplotlib.figure import Figure  # no pyplot: no global state, no GUI backend

    lay = cached_layout(hand)
    labels = lay.labels
    dpi = 100
    frame_h, frame_w = rows[0].frames().shape[1:3] if rows else (120, 160)
    # Frames at SHEET_FRAME_HEIGHT pixels (nearest neighbour: 320 x 240 for
    # the default 160 x 120), the map beside each at the frame's height.
    fh = SHEET_FRAME_HEIGHT
    fw = int(round(fh * frame_w / frame_h))
    mw = min(fh * lay.size[0] / lay.size[1], 1.25 * fw)  # a very wide hand is letterboxed
    gap, cell_gap, left = 6, 16, 14
    cell_w = fw + gap + mw
    cap_h, title_h, row_gap = 17, 26, 14
    width = left * 2 + FRAMES_PER_ROW * cell_w + (FRAMES_PER_ROW - 1) * cell_gap
    head_h, foot_h = 64, 118
    row_h = title_h + cap_h + fh + cap_h + row_gap
    height = head_h + len(rows) * row_h + foot_h
    fig = Figure(figsize=(width / dpi, height / dpi), dpi=dpi, facecolor="white")

    def axes(x, y, w, h):  # pixel box, y from the top
        return fig.add_axes([x / width, 1 - (y + h) / height, w / width, h / height])

    n_vt = sum(r.kind == "vt" for r in rows)
    n_h = len(rows) - n_vt
    totals = manifest.get("totals") or {}
    splits = ", ".join(f"{s} {totals[f'{s}_episodes']}" for s in fmt.SPLITS if f"{s}_episodes" in totals)
    n_eps = len(manifest.get("episodes", []))
    n_seqs = len(manifest.get("hand_sequences", []))
    fig.text(
        left / width, 1 - 10 / height,
        f"Mirror Touch dataset '{manifest.get('name', '?')}' ({manifest.get('source', 'unknown source')})  -  "
        f"{n_eps} VT episodes{f' ({splits})' if splits else ''}, " + (f"{n_seqs} human sequences" if n_seqs else "no human sequences"),
        ha="left", va="top", fontsize=17, fontweight="bold",
    )
    fig.text(
        left / width, 1 - 38 / height,
        f"Contact sheet: {n_vt} VT episode{'s' * (n_vt != 1)}" + (f" and {n_h} human sequence{'s' * (n_h != 1)}" if n_h else "")
        + f", {FRAMES_PER_ROW} frames each sampled around the contacts.  Hand '{hand.name}': "
        f"{hand.n_taxels} taxels on {hand.n_sensors} sensors, {hand.n_fingers} fingers.",
        ha="left", va="top", fontsize=11.5, color="#333",
    )
    y = head_h
    for row in rows:
        fig.text(left / width, 1 - (y + 4) / height, _row_title(row), ha="left", va="top", fontsize=12.5,
                 fontweight="bold", color="#111" if row.kind == "vt" else "#6a2c91")
        robot_of = row.robot_index()
        src_frames = row.frames()
        paired = robot_of >= 0
        peak_robot = force_magnitude(row.robot.forces).max(1)
        sensor_peak = sensor_max_force(hand, row.robot.forces)
        contact_t = np.zeros((len(robot_of), hand.n_sensors), bool)
        weight_t = np.zeros((len(robot_of), hand.n_sensors))
        contact_t[paired] = row.robot.contact[robot_of[paired]]
        weight_t[paired] = sensor_peak[robot_of[paired]]
        # human rows: sample among the frames that have a robot pair
        pool = np.flatnonzero(paired) if paired.any() else np.arange(len(robot_of))
        picks = pool[sample_frames(contact_t[pool], weight_t[pool])]
        yc = y + title_h
        for c, t in enumerate(picks):
            x = left + c * (cell_w + cell_gap)
            r = int(robot_of[t])
            if row.kind == "vt":
                cap = f"frame {t}  (t = {t / FPS:.2f} s)"
            else:
                cap = f"human frame {t}  ->  robot frame {r}" if r >= 0 else f"human frame {t}  (no pair)"
            fig.text(x / width, 1 - yc / height, cap, ha="left", va="top", fontsize=10.5, color="#222")
            ax = axes(x, yc + cap_h, fw, fh)
            ax.imshow(_fit(src_frames[t], fh, fw), interpolation="nearest")
            ax.set_xticks([])
            ax.set_yticks([])
            for sp in ax.spines.values():
                sp.set_color("#999")
            mx = axes(x + fw + gap, yc + cap_h, mw, fh)
            if r >= 0:
                contact = row.robot.contact[r]
                draw_tactile_map(mx, hand, row.robot.forces[r], contact, max_force=max_force, layout=lay, label_size=6.5, gamma=PREVIEW_GAMMA)
                peak = float(peak_robot[r])
                text = _sensor_list(labels, contact) + (f"   |  peak {peak:.2f} N" if peak >= 0.005 else "")
            else:
                draw_tactile_map(mx, hand, np.zeros(hand.n_taxels), None, max_force=max_force, layout=lay, label_size=6.5, gamma=PREVIEW_GAMMA)
                contact, text = None, _sensor_list(labels, None)
            on = contact is not None and contact.any()
            fig.text(x / width, 1 - (yc + cap_h + fh + 3) / height, text, ha="left", va="top", fontsize=10.5,
                     color="#00809a" if on else "#777", fontweight="bold" if on else "normal")
        y += row_h
    if not rows:
        fig.text(0.5, 1 - (head_h + 20) / height, "(no readable episodes in this dataset)", ha="center", va="top", fontsize=14)

    # Footer: one shared colour bar and the key.
    fy = height - foot_h + 12
    cw = min(560, width * 0.3)
    cax = axes(left, fy + 20, cw, 16)
    norm = PowerNorm(PREVIEW_GAMMA, 0, max_force) if PREVIEW_GAMMA != 1 else Normalize(0, max_force)
    cb = fig.colorbar(ScalarMappable(norm, cmap=DEFAULT_CMAP), cax=cax, orientation="horizontal")
    fracs = [0.05, 0.25, 0.5] if PREVIEW_GAMMA < 0.8 else [0.25, 0.5, 0.75]
    # round tick values (1, 2, 2.5, 5 x 10^k) near those fractions of the scale
    nice = sorted({m * 10.0**e for e in range(-3, 4) for m in (1, 2, 2.5, 5)})
    ticks = sorted({0.0, max_force} | {min(nice, key=lambda v: abs(np.log(v / (f * max_force)))) for f in fracs})
    ticks = [v for v in ticks if v <= max_force]
    cb.set_ticks(ticks)
    cb.set_ticklabels([f"{v:g}" for v in ticks])
    cax.tick_params(labelsize=10)
    fig.text(left / width, 1 - fy / height, "|F| per taxel (N)", ha="left", va="top", fontsize=11, fontweight="bold")
    scale = "square-root colour scale" if PREVIEW_GAMMA == 0.5 else ("linear colour scale" if PREVIEW_GAMMA == 1 else f"colour scale |F|^{PREVIEW_GAMMA:g}")
    fig.text(left / width, 1 - (fy + 62) / height, f"{scale}, 0 - {max_force:g} N, clipped above", ha="left", va="top", fontsize=10, color="#333")
    kx = left + cw + 60
    names = hand.sensor_names
    chars = max(40, int((width - kx - left) / 6.6))
    note = (
        "Tactile map: the palm seen from the front (x across the palm towards the thumb to the right, fingers up), "
        f"each taxel a square at its rest position{f', pads magnified {lay.pad_scale:g}x about their centres' if lay.pad_scale != 1 else ''}. "
        "Cyan outline and bold label: sensor in contact"
        + (f" (largest taxel force above {_threshold(rows):g} N)." if _threshold(rows) else ".")
    )
    key = "Sensors: " + "   ".join(f"{labels[s]} = {names[s]}" for s in range(hand.n_sensors))
    lines = textwrap.wrap(note, chars) + textwrap.wrap(key, chars)
    if len(lines) > 5:
        lines = lines[:4] + [lines[4][: chars - 3] + "..."]
    fig.text(kx / width, 1 - fy / height, "\n".join(lines), ha="left", va="top", fontsize=10.5, color="#222", linespacing=1.5)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png", facecolor="white")
    _readable(path)


def _threshold(rows: list[_Row]) -> float:
    for r in rows:
        v = r.robot.meta.get("contact_threshold_n")
        if v:
            return float(v)
    return 0.0


# ----------------------------------------------------------------------- video
def _upscale(img: np.ndarray, factor: int) -> np.ndarray:
    return cv2.resize(img, (img.shape[1] * factor, img.shape[0] * factor), interpolation=cv2.INTER_NEAREST)


def _fit(img: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resize to (height, width) keeping pixels crisp: nearest-neighbour by a
    whole factor, then area-averaging for the rest."""
    h, w = img.shape[:2]
    k = max(1, int(np.ceil(max(height / h, width / w))))
    if k > 1:
        img = _upscale(img, k)
    if img.shape[:2] != (height, width):
        img = cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA)
    return img


def _panel_label(img: np.ndarray, text: str, scale: float = 0.45) -> None:
    (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.rectangle(img, (0, 0), (w + 10, h + 10), (0, 0, 0), -1)
    put_text(img, text, (5, h + 4), scale, TEXT)


class _FingerStrip:
    """Per-finger largest taxel force: a bar (now) and a trace (whole episode) with a cursor."""

    def __init__(self, hand: HandDescription, finger_force: np.ndarray, width: int, height: int, max_force: float, threshold: float, over: str = "the episode"):
        self.f = finger_force  # (T, F)
        self.max_force = max_force
        self.lut = colormap_lut(DEFAULT_CMAP)
        self.width, self.height = width, height
        n_f = max(1, hand.n_fingers)
        self.top = 20
        self.lane = (height - self.top - 4) / n_f
        self.name_w, self.bar_w = 70, 170
        self.x_trace = self.name_w + self.bar_w + 70
        self.trace_w = width - self.x_trace - 10
        bg = np.empty((height, width, 3), np.uint8)
        bg[:] = BACKGROUND
        put_text(bg, f"largest taxel force per finger, now (bar 0 - {max_force:g} N)", (8, 14), 0.4, LABEL)
        put_text(bg, f"over {over}  (cyan: now; dashed: contact threshold {threshold:g} N)" if threshold else f"over {over}  (cyan: now)", (self.x_trace, 14), 0.4, LABEL)
        t = len(finger_force)
        xs = self.x_trace + (np.arange(t) * (self.trace_w - 1) / max(1, t - 1))
        for i, name in enumerate(hand.fingers):
            y0 = self.top + i * self.lane
            y1 = y0 + self.lane - 3
            put_text(bg, name[:9], (8, int(y1 - self.lane * 0.25)), 0.42, TEXT)
            cv2.rectangle(bg, (self.name_w, int(y0)), (self.name_w + self.bar_w, int(y1)), OUTLINE, 1)
            cv2.rectangle(bg, (self.x_trace, int(y0)), (self.x_trace + self.trace_w, int(y1)), (40, 43, 50), -1)
            val = np.clip(finger_force[:, i] / max_force, 0, 1)
            ys = y1 - val * (y1 - y0 - 1)
            poly = np.concatenate([[[xs[0], y1]], np.stack([xs, ys], 1), [[xs[-1], y1]]])
            cv2.fillPoly(bg, [np.round(poly * 16).astype(np.int32)], (120, 128, 150), cv2.LINE_AA, 4)
            cv2.polylines(bg, [np.round(np.stack([xs, ys], 1) * 16).astype(np.int32)], False, (215, 220, 235), 1, cv2.LINE_AA, 4)
            if threshold and threshold < max_force:
                yt = int(round(y1 - threshold / max_force * (y1 - y0 - 1)))
                for xd in range(self.x_trace, self.x_trace + self.trace_w, 8):
                    cv2.line(bg, (xd, yt), (min(xd + 4, self.x_trace + self.trace_w), yt), (150, 150, 90), 1)
        self.xs = xs
        self.background = bg

    def render(self, t: int | None) -> np.ndarray:
        img = self.background.copy()
        for i in range(self.f.shape[1]):
            y0 = int(self.top + i * self.lane) + 2
            y1 = int(self.top + i * self.lane + self.lane - 3) - 2
            if t is None:
                continue
            v = float(self.f[t, i])
            frac = min(1.0, v / self.max_force)
            if frac > 0:
                # the map's colour for this force, kept off the near-black low end
                colour = tuple(int(c) for c in self.lut[int(round(max(0.3, frac**PREVIEW_GAMMA) * 255))])
                cv2.rectangle(img, (self.name_w + 2, y0), (self.name_w + 2 + int(frac * (self.bar_w - 4)), y1), colour, -1)
            put_text(img, f"{v:.3f}", (self.name_w + self.bar_w + 8, y1 - 1), 0.42, TEXT)
        if t is not None:
            x = int(round(self.xs[t]))
            cv2.line(img, (x, self.top - 2), (x, self.height - 3), HIGHLIGHT, 1)
        return img


def _header(width: int, height: int, left: str, right: str) -> np.ndarray:
    img = np.empty((height, width, 3), np.uint8)
    img[:] = (8, 9, 11)
    put_text(img, left, (8, height - 11), 0.5, TEXT)
    (w, _), _ = cv2.getTextSize(right, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    put_text(img, right, (width - w - 8, height - 11), 0.5, HIGHLIGHT if "contact:" in right else LABEL)
    return img


def _even(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    if h % 2 or w % 2:
        out = np.empty((h + h % 2, w + w % 2, 3), np.uint8)
        out[:] = BACKGROUND
        out[:h, :w] = img
        return out
    return img


def _readable(path: Path) -> None:
    """Give a written file the usual permissions (the atomic writer's
    temporary file is private): a preview is for sharing."""
    import os

    umask = os.umask(0)
    os.umask(umask)
    try:
        os.chmod(path, 0o666 & ~umask)
    except OSError:
        pass


def write_mp4(path: Path, frames, fps: int = FPS, crf: int = 18) -> int:
    """Encode an iterable of (H, W, 3) uint8 RGB images (all one size) as a
    browser-playable H.264 MP4; return the frame count."""
    import av

    n = 0
    with atomic_path(path) as tmp:
        container = av.open(str(tmp), mode="w", format="mp4", options={"movflags": "+faststart"})
        try:
            stream = None
            for img in frames:
                img = _even(np.ascontiguousarray(img, dtype=np.uint8))
                if stream is None:
                    stream = container.add_stream("libx264", rate=fps, options={"crf": str(crf), "preset": "medium"})
                    stream.width, stream.height = img.shape[1], img.shape[0]
                    stream.pix_fmt = "yuv420p"
                frame = av.VideoFrame.from_ndarray(img, format="rgb24")
                for packet in stream.encode(frame):
                    container.mux(packet)
                n += 1
            if stream is not None:
                for packet in stream.encode():
                    container.mux(packet)
        finally:
            container.close()
    _readable(path)
    return n


def _episode_frames(row: _Row, hand: HandDescription, max_force: float):
    """Frames of the episode (VT row) or sequence (human row) video."""
    labels = cached_layout(hand).labels
    robot = row.robot
    robot_of = row.robot_index()
    frames = row.frames()
    k = VIDEO_UPSCALE
    cam_h, cam_w = frames.shape[1] * k, frames.shape[2] * k
    tmap = TactileMapRenderer(hand, height=cam_h, max_force=max_force, gamma=PREVIEW_GAMMA)
    thr = float(robot.meta.get("contact_threshold_n") or 0.0)
    strip_w = (cam_w * (2 if row.human is not None else 1)) + tmap.width
    strip = _FingerStrip(
        hand, finger_max_force(hand, robot.forces), strip_w, 30 + 24 * max(1, hand.n_fingers), max_force, thr,
        over="the episode" if row.human is None else "the paired robot episode",
    )
    head_h = 34
    e = robot.meta
    unseen = " (unseen)" if e.get("unseen_object") else ""
    if row.kind == "vt":
        title = f"VT episode {row.item['id']}  |  {e.get('object', '?')}{unseen}  |  split {e.get('split', '?')}  |  robot domain"
    else:
        title = f"Human seq {row.item['id']} <-> VT episode {e.get('episode', '?')}  |  {e.get('object', '?')}{unseen}  |  split {e.get('split', '?')}"
    blank_map = tmap.render(np.zeros(hand.n_taxels))
    blank_map = (blank_map * 0.45).astype(np.uint8)
    put_text(blank_map, "no paired robot frame", (blank_map.shape[1] // 2, blank_map.shape[0] // 2), 0.6, TEXT, anchor="center")
    for t in range(len(frames)):
        r = int(robot_of[t])
        cam = _upscale(frames[t], k)
        _panel_label(cam, "robot camera" if row.kind == "vt" else "human camera")
        panels = [cam]
        if row.human is not None:
            if r >= 0:
                rob = _upscale(robot.frames[r], k)
                _panel_label(rob, f"paired robot frame {r}")
            else:
                rob = np.zeros_like(cam)
                put_text(rob, "no paired robot frame", (cam_w // 2, cam_h // 2), 0.6, LABEL, anchor="center")
            panels.append(rob)
        tac = tmap.render(robot.forces[r], robot.contact[r]) if r >= 0 else blank_map.copy()
        _panel_label(tac, "robot tactile map" + (f" (frame {r})" if row.human is not None and r >= 0 else ""))
        panels.append(tac)
        body = np.concatenate(panels, axis=1)
        if row.kind == "vt":
            where = f"frame {t}/{len(frames) - 1}  t={t / FPS:.2f} s"
        else:
            where = f"human frame {t} -> robot frame {r}" if r >= 0 else f"human frame {t} (no pair)"
        right = _sensor_list(labels, robot.contact[r] if r >= 0 else None)
        head = _header(body.shape[1], head_h, f"{title}  |  {where}", right)
        yield np.concatenate([head, body, strip.render(r if r >= 0 else None)], axis=0)


# ----------------------------------------------------------------------- entry point
class PreviewIncomplete(fmt.DatasetFormatError):
    """Some episode or sequence files could not be read: the preview was made
    of the others (``written``, as :func:`write_preview` returns it), and
    ``problems`` says, by file, what is wrong with each."""

    def __init__(self, root: Path, problems: dict[str, str], written: dict[str, Path]):
        self.problems, self.written = problems, written
        made = f"the preview was made of the others ({', '.join(p.name for p in written.values())})" if written else "no preview was made"
        super().__init__(f"{root}: {len(problems)} episode or sequence file(s) could not be read, and {made}:\n"
                         + "\n".join(f"  {why}" for why in problems.values()))


def write_preview(
    root: str | Path,
    out_dir: str | Path | None = None,
    episodes: list[int] | None = None,
    n_episodes: int = 4,
    video_episode: int | None = None,
    sequences: list[int] | None = None,
    n_sequences: int = 2,
    video_sequence: int | None = None,
    max_force: float | None = None,
) -> dict[str, Path]:
    """Write the preview of the dataset in ``root``; return ``{name: path}``.

    ``episodes`` / ``sequences``: ids to show on the contact sheet (default:
    ``n_episodes`` / ``n_sequences`` chosen automatically, see the module
    docstring); ``video_episode`` / ``video_sequence``: the ids to make videos
    of (default: the shown episode with most contact, the first shown
    sequence); ``max_force``: top of the colour scale in newtons (default: a
    round number at or above the 95th percentile of the per-frame largest
    taxel force over the shown episodes' contact frames). Keys of the result: ``contact_sheet``, ``episode_video`` and,
    where the dataset has human sequences, ``sequence_video``.

    A file that cannot be read (corrupt, truncated, of another hand) is left
    out, and chosen episodes are replaced by others; after the preview of the
    rest is written, :class:`PreviewIncomplete` names each such file and what is
    wrong with it (nothing is written when none can be read).
    """
    root = Path(root)
    manifest = fmt.read_manifest(root)
    hand = fmt.load_hand(root)
    sizes = fmt.hand_sizes(hand)
    out = Path(out_dir) if out_dir is not None else root / "preview"
    ep_items = {e["id"]: e for e in manifest.get("episodes", [])}
    seq_items = {s["id"]: s for s in manifest.get("hand_sequences", [])}

    def pick(ids, table, what):
        missing = [i for i in ids if i not in table]
        if missing:
            raise ValueError(f"{root}: no {what} {', '.join(map(str, missing))} in this dataset")
        return [table[i] for i in ids]

    bad: dict[str, str] = {}  # file -> what is wrong with it
    cache: dict[str, fmt.Episode | None] = {}

    def read(item: dict, checked: dict | None) -> fmt.Episode | None:
        """The file of manifest entry ``item``, or None (and why, into ``bad``)."""
        if item["file"] not in cache:
            try:
                cache[item["file"]] = fmt.read_episode(root / item["file"], checked)
            except fmt.DatasetFormatError as exc:
                cache[item["file"]], bad[item["file"]] = None, str(exc)
        return cache[item["file"]]

    def episode(i: int) -> fmt.Episode | None:
        return read(ep_items[i], sizes)

    def sequence_ok(s: dict) -> bool:
        return s["episode"] in ep_items and episode(s["episode"]) is not None and read(s, None) is not None

    # chosen ones that cannot be read are passed over, and others chosen in their place
    if episodes is not None:
        shown_eps = [e for e in pick(episodes, ep_items, "episode") if episode(e["id"]) is not None]
    else:
        shown_eps = choose_episodes(root, manifest, hand, n_episodes, bad)
        while not all(episode(e["id"]) is not None for e in shown_eps):
            shown_eps = choose_episodes(root, manifest, hand, n_episodes, bad)
    if sequences is not None:
        shown_seqs = [s for s in pick(sequences, seq_items, "human sequence") if sequence_ok(s)]
    else:
        shown_seqs = choose_sequences(root, manifest, hand, n_sequences, bad)
        while not all(sequence_ok(s) for s in shown_seqs):
            shown_seqs = choose_sequences(root, manifest, hand, n_sequences, bad)
    if video_episode is None:
        video_item = max(shown_eps, key=lambda e: (_contact_frames(root, e, hand), -e["id"])) if shown_eps else None
        if video_item is None:
            video_item = next((e for e in ep_items.values() if e["file"] not in bad and episode(e["id"]) is not None), None)
    else:
        video_item = pick([video_episode], ep_items, "episode")[0]
        video_item = video_item if episode(video_item["id"]) is not None else None
    if video_sequence is None:
        vseq = shown_seqs[0] if shown_seqs else None
    else:
        vseq = pick([video_sequence], seq_items, "human sequence")[0]
        vseq = vseq if sequence_ok(vseq) else None

    rows = [_Row("vt", e, episode(e["id"])) for e in shown_eps]
    for s in shown_seqs:
        rows.append(_Row("human", s, episode(s["episode"]), read(s, None)))
    if bad and not rows and video_item is None and vseq is None:
        raise PreviewIncomplete(root, bad, {})
    if max_force is None:
        max_force = nice_max_force(robust_peak([r.robot for r in rows]))

    out.mkdir(parents=True, exist_ok=True)
    remove_files(stale_temp_files(out, _PREVIEW_FILES.fullmatch))  # a killed preview's half-written video
    written: dict[str, Path] = {}
    sheet = out / CONTACT_SHEET
    _write_contact_sheet(sheet, rows, hand, manifest, max_force)
    written["contact_sheet"] = sheet
    if video_item is not None:
        row = _Row("vt", video_item, episode(video_item["id"]))
        path = out / f"episode_{video_item['id']:05d}.mp4"
        write_mp4(path, _episode_frames(row, hand, max_force))
        written["episode_video"] = path
    if vseq is not None:
        row = _Row("human", vseq, episode(vseq["episode"]), read(vseq, None))
        path = out / f"sequence_{vseq['id']:05d}.mp4"
        write_mp4(path, _episode_frames(row, hand, max_force))
        written["sequence_video"] = path
    if bad:
        raise PreviewIncomplete(root, bad, written)
    return written
