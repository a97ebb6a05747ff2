"""A hand's taxels drawn as a flat, hand-shaped ("somatotopic") force map.

The map flattens each taxel's canonical position (hand frame, zero pose) to
its ``x, y``: x across the palm towards the thumb is drawn to the right, y
along the fingers upwards, so the map is the palm seen from in front and every
pad sits where its finger segment is. Each taxel is a small square oriented
along its shear-u axis and sized from its nearest-neighbour pitch, coloured by
the magnitude of its force (a perceptual colormap from 0 to ``max_force``).
Behind the taxels a faint silhouette of the hand's shell geometry gives the
shape; each sensor's pad gets a faint outline and an abbreviated name, and the
sensors in contact are outlined in a highlight colour.

Two renderers share one :class:`TactileLayout`:

* :class:`TactileMapRenderer` (OpenCV): precomputes which pixel shows which
  taxel once, then a frame is one colour look-up and one scatter into a copy
  of the static background (a fraction of a millisecond at video sizes);
  :func:`render_tactile_map` caches renderers for repeated calls.
* :func:`draw_tactile_map` (matplotlib): vector patches onto an ``Axes``, for
  figures.

Nothing here assumes a taxel, sensor or finger count; everything is read from
the :class:`~mtnet.hand.description.HandDescription`.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass

import cv2
import numpy as np

from mtnet.hand.description import HandDescription

DEFAULT_MAX_FORCE = 0.6  # N, top of the colour scale
DEFAULT_CMAP = "inferno"
LUT_STEPS = 1024  # force -> colour table resolution

# Colours (RGB, 0-255) shared by both renderers.
BACKGROUND = (18, 20, 24)
SILHOUETTE = (54, 58, 66)
PAD = (10, 10, 14)  # inside a pad's outline, between its taxels
OUTLINE = (120, 126, 138)
LABEL = (176, 182, 194)
HIGHLIGHT = (0, 229, 255)  # cyan: far from every colour of the map's colormaps
TEXT = (228, 230, 235)


def _rgb01(c) -> tuple[float, float, float]:
    return tuple(v / 255.0 for v in c)


# ----------------------------------------------------------------------- layout
def abbreviate_sensor_names(names: list[str]) -> list[str]:
    """Short unique labels: the initials of ``_``/``-``/space separated words
    (``index_proximal`` -> ``IP``, ``thumb_distal`` -> ``TD``), longer
    prefixes of the words where initials would clash, the index as a last
    resort."""

    def words(name: str) -> list[str]:
        return [w for w in name.replace("-", "_").replace(" ", "_").split("_") if w] or [name or "?"]

    out: list[str] = []
    for k in range(1, 5):
        out = ["".join(w[:k] for w in words(n)).upper() if len(words(n)) > 1 else words(n)[0][: k + 2].upper() for n in names]
        if len(set(out)) == len(out):
            return out
    return [f"{a}{i}" for i, a in enumerate(out)]


@dataclass
class TactileLayout:
    """The flat map of one hand, in metres (x right, y up).

    ``pos`` (N, 2) taxel centres, ``axis_u`` (N, 2) unit in-plane direction of
    each taxel's square, ``pitch`` (N,) its side, ``outlines`` one closed
    polygon (K, 2) per sensor around its pad, ``label_anchor`` (S, 2) a point
    on the pad's outline and ``label_dir`` (S, 2) the unit direction its
    abbreviation (``labels``) is pushed out to (the pad's proximal side),
    ``silhouette`` convex polygons of the hand's shell geometry at rest,
    ``bounds`` (xmin, ymin, xmax, ymax) of what the map shows and
    ``pad_scale`` how much each pad was magnified about its own centre.
    """

    pos: np.ndarray
    axis_u: np.ndarray
    pitch: np.ndarray
    taxel_sensor: np.ndarray
    taxel_finger: np.ndarray
    outlines: list[np.ndarray]
    label_anchor: np.ndarray
    label_dir: np.ndarray
    labels: list[str]
    silhouette: list[np.ndarray]
    bounds: tuple[float, float, float, float]
    pad_scale: float = 1.0

    @property
    def n_taxels(self) -> int:
        return int(self.pos.shape[0])

    @property
    def axis_v(self) -> np.ndarray:
        return np.stack([-self.axis_u[:, 1], self.axis_u[:, 0]], 1)

    def taxel_squares(self, fill: float = 1.0) -> np.ndarray:
        """(N, 4, 2) corners of each taxel's square, side ``fill * pitch``."""
        h = (0.5 * fill * self.pitch)[:, None]
        u, v = self.axis_u * h, self.axis_v * h
        c = self.pos
        return np.stack([c - u - v, c + u - v, c + u + v, c - u + v], 1)

    @property
    def size(self) -> tuple[float, float]:
        x0, y0, x1, y1 = self.bounds
        return x1 - x0, y1 - y0


def _hull(points: np.ndarray) -> np.ndarray:
    if len(points) < 3:
        return np.asarray(points, dtype=np.float64).reshape(-1, 2)
    scale = 1e6  # cv2.convexHull wants float32; work in micrometres
    hull = cv2.convexHull((np.asarray(points) * scale).astype(np.float32))
    return hull.reshape(-1, 2).astype(np.float64) / scale


def _silhouette(hand: HandDescription) -> list[np.ndarray]:
    """Convex outlines of every shell primitive at the zero pose, flattened to x, y."""
    try:
        from mtnet.hand.kinematics import Kinematics, geom_mesh

        rest = Kinematics(hand).link_transforms(np.zeros(hand.n_joints))
    except Exception:  # a hand without usable kinematics still gets its taxels drawn
        return []
    polys = []
    for link, t in zip(hand.links, rest):
        for g in link.geoms:
            if g.role != "shell":
                continue
            try:
                v = np.asarray(geom_mesh(g).vertices)
            except Exception:
                continue
            p = v @ t[:3, :3].T + t[:3, 3]
            polys.append(_hull(p[:, :2]))
    return [p for p in polys if len(p) >= 3]


def _pad_outline(corners: np.ndarray, grow: float) -> np.ndarray:
    """Convex hull of a pad's taxel corners, pushed out by ``grow``."""
    hull = _hull(corners)
    if len(hull) >= 3:
        centre = hull.mean(0)
        radial = hull - centre
        r = np.linalg.norm(radial, axis=1, keepdims=True)
        hull = hull + radial / np.maximum(r, 1e-12) * grow
    return hull


def _inside_any(points: np.ndarray, polygons: list[np.ndarray]) -> np.ndarray:
    ok = np.zeros(len(points), bool)
    for poly in polygons:
        poly32 = (poly * 1e6).astype(np.float32).reshape(-1, 1, 2)
        for i in np.flatnonzero(~ok):
            ok[i] = cv2.pointPolygonTest(poly32, (float(points[i, 0] * 1e6), float(points[i, 1] * 1e6)), False) >= 0
    return ok


def _auto_pad_scale(pos, pitch, sensor, n_sensors, silhouette, max_scale=2.0) -> float:
    """The largest magnification (<= ``max_scale``) that keeps every pad's
    outline off the other pads and, where the hand has shell geometry, inside
    its silhouette (so a pad stays on its finger)."""
    from scipy.spatial import cKDTree

    centres = np.zeros((n_sensors, 2))
    for s in range(n_sensors):
        centres[s] = pos[sensor == s].mean(0)
    med = float(np.median(pitch))
    for k in np.arange(max_scale, 1.0, -0.05):
        p = centres[sensor] + k * (pos - centres[sensor])
        # pads apart: nearest taxel of another sensor at least 3 (scaled) pitches away
        tree = cKDTree(p)
        pairs = tree.query_pairs(3.0 * k * med, output_type="ndarray")
        if len(pairs) and (sensor[pairs[:, 0]] != sensor[pairs[:, 1]]).any():
            continue
        if silhouette:
            ring = []
            for s in range(n_sensors):
                sq = p[sensor == s]
                ring.append(_pad_outline(sq, 1.1 * k * med))
            if not _inside_any(np.concatenate(ring), silhouette).all():
                continue
        return float(round(k, 2))
    return 1.0


def taxel_layout(
    hand: HandDescription,
    positions: np.ndarray | None = None,
    silhouette: bool = True,
    crop: str = "taxels",
    margin: float = 0.04,
    pad_scale: float | str = "auto",
) -> TactileLayout:
    """Flatten ``hand``'s taxels to the 2-D map.

    ``positions`` (N, 2), when given, replaces the default flattening (the
    canonical ``x, y``), e.g. for a hand whose pads overlap when seen from the
    front. ``pad_scale`` magnifies each sensor's pad about its own centre so
    its taxels read at map sizes (pads stay where their segments are; taxel
    squares grow with them); ``"auto"`` picks the largest factor up to 2 that
    keeps pads apart and on their fingers, ``1`` draws true size.
    ``crop="taxels"`` frames the map on the pads (plus ``margin`` of their
    extent: the silhouette shows the fingers and the top of the palm);
    ``crop="hand"`` frames the whole silhouette.
    """
    from scipy.spatial import cKDTree

    n = hand.n_taxels
    if n == 0:
        raise ValueError(f"hand {hand.name!r} has no taxels to draw")
    if crop not in ("taxels", "hand"):
        raise ValueError(f"crop must be 'taxels' or 'hand', not {crop!r}")
    pos = np.asarray(hand.taxel_pos[:, :2] if positions is None else positions, dtype=np.float64)
    if pos.shape != (n, 2):
        raise ValueError(f"positions must have shape ({n}, 2), got {pos.shape}")
    sensor = np.asarray(hand.taxel_sensor, dtype=np.int64)
    # In-plane orientation: the projected shear-u axis (along the finger for
    # the default hand), the x axis where it is perpendicular to the plane.
    u = np.asarray(hand.taxel_shear_u[:, :2], dtype=np.float64) if positions is None else np.tile([1.0, 0.0], (n, 1))
    norm = np.linalg.norm(u, axis=1)
    u = np.where(norm[:, None] > 1e-6, u / np.maximum(norm, 1e-12)[:, None], [1.0, 0.0])
    # Pitch: the nearest neighbour in the plane (the sensor's own taxels first).
    pitch = np.full(n, np.nan)
    for s in range(hand.n_sensors):
        idx = np.flatnonzero(sensor == s)
        if len(idx) >= 2:
            d, _ = cKDTree(pos[idx]).query(pos[idx], k=2)
            pitch[idx] = d[:, 1]
    if n >= 2:
        d, _ = cKDTree(pos).query(pos, k=2)
        pitch = np.where(np.isfinite(pitch), pitch, d[:, 1])
    fallback = float(np.nanmedian(pitch)) if np.isfinite(pitch).any() else 1e-3
    pitch = np.where(np.isfinite(pitch) & (pitch > 1e-6), pitch, fallback)
    pitch = np.minimum(pitch, 3 * float(np.median(pitch)))  # a stray far taxel stays small

    shell = _silhouette(hand) if silhouette else []
    if pad_scale == "auto":
        k = _auto_pad_scale(pos, pitch, sensor, hand.n_sensors, shell)
    else:
        k = float(pad_scale)
        if not k > 0:
            raise ValueError("pad_scale must be positive or 'auto'")
    if k != 1.0:
        centres = np.stack([pos[sensor == s].mean(0) for s in range(hand.n_sensors)])
        pos = centres[sensor] + k * (pos - centres[sensor])
        pitch = pitch * k

    layout = TactileLayout(
        pos=pos,
        axis_u=u,
        pitch=pitch,
        taxel_sensor=sensor,
        taxel_finger=np.asarray(hand.taxel_finger, dtype=np.int64),
        outlines=[],
        label_anchor=np.zeros((hand.n_sensors, 2)),
        label_dir=np.zeros((hand.n_sensors, 2)),
        labels=abbreviate_sensor_names(hand.sensor_names),
        silhouette=shell,
        bounds=(0.0, 0.0, 1.0, 1.0),
        pad_scale=k,
    )
    squares = layout.taxel_squares(1.0)
    med = float(np.median(pitch))
    for s in range(hand.n_sensors):
        idx = np.flatnonzero(sensor == s)
        corners = squares[idx].reshape(-1, 2)
        hull = _pad_outline(corners, 0.6 * med)
        layout.outlines.append(hull)
        # The label sits just past the pad's proximal end (along -u), in the
        # gap between segments.
        axis = u[idx].mean(0)
        axis = axis / max(np.linalg.norm(axis), 1e-12)
        centre = corners.mean(0)
        extent = float(((hull - centre) @ axis).min()) if len(hull) else 0.0
        layout.label_anchor[s] = centre + axis * extent
        layout.label_dir[s] = -axis

    lo = squares.reshape(-1, 2).min(0)
    hi = squares.reshape(-1, 2).max(0)
    for poly in layout.outlines:
        if len(poly):
            lo, hi = np.minimum(lo, poly.min(0)), np.maximum(hi, poly.max(0))
    if crop == "hand" and shell:
        allp = np.concatenate(shell)
        lo, hi = np.minimum(lo, allp.min(0)), np.maximum(hi, allp.max(0))
    # room for the labels past the proximal ends and a margin all round
    pad = margin * float(max(hi - lo)) + 4 * med
    layout.bounds = (float(lo[0] - pad), float(lo[1] - pad), float(hi[0] + pad), float(hi[1] + pad))
    return layout


# Layouts are cached per hand object (HandDescription is mutable, so unhashable).
_LAYOUT_CACHE: dict[tuple, tuple[weakref.ref, TactileLayout]] = {}


def cached_layout(hand: HandDescription, **kwargs) -> TactileLayout:
    key = (id(hand), tuple(sorted(kwargs.items())))
    hit = _LAYOUT_CACHE.get(key)
    if hit is not None and hit[0]() is hand:
        return hit[1]
    layout = taxel_layout(hand, **kwargs)
    for k in [k for k, (ref, _) in _LAYOUT_CACHE.items() if ref() is None]:
        del _LAYOUT_CACHE[k]
    _LAYOUT_CACHE[key] = (weakref.ref(hand), layout)
    return layout


# ----------------------------------------------------------------------- forces
def force_magnitude(forces: np.ndarray) -> np.ndarray:
    """(..., N, 3) force vectors -> (..., N) magnitudes; (..., N) passes through."""
    f = np.asarray(forces, dtype=np.float32)
    if f.ndim >= 2 and f.shape[-1] == 3:
        return np.sqrt(np.einsum("...i,...i->...", f, f))
    return f


def group_max(index: np.ndarray, n_groups: int, values: np.ndarray) -> np.ndarray:
    """(..., N) values -> (..., n_groups): the largest value of each group
    (taxels grouped by ``index``, e.g. ``hand.taxel_finger``); 0 for an empty group."""
    values = np.asarray(values)
    out = np.zeros(values.shape[:-1] + (n_groups,), dtype=np.float32)
    for g in range(n_groups):
        mask = index == g
        if mask.any():
            out[..., g] = values[..., mask].max(axis=-1)
    return out


def finger_max_force(hand: HandDescription, forces: np.ndarray) -> np.ndarray:
    """(..., N, 3) forces (or (..., N) magnitudes) -> (..., F) largest taxel force per finger."""
    return group_max(hand.taxel_finger, hand.n_fingers, force_magnitude(forces))


def sensor_max_force(hand: HandDescription, forces: np.ndarray) -> np.ndarray:
    """(..., N, 3) forces (or (..., N) magnitudes) -> (..., S) largest taxel force per sensor."""
    return group_max(hand.taxel_sensor, hand.n_sensors, force_magnitude(forces))


def colormap_lut(cmap: str = DEFAULT_CMAP, n: int = 256) -> np.ndarray:
    """(n, 3) uint8 RGB table of a matplotlib colormap."""
    from matplotlib import colormaps

    return (colormaps[cmap](np.linspace(0, 1, n))[:, :3] * 255 + 0.5).astype(np.uint8)


def put_text(img, text, org, scale, color, thickness=1, anchor="left"):
    """cv2.putText with horizontal anchoring (left/centre/right) at baseline org."""
    font = cv2.FONT_HERSHEY_SIMPLEX
    (w, h), _ = cv2.getTextSize(text, font, scale, thickness)
    x, y = org
    if anchor == "center":
        x -= w // 2
        y += h // 2
    elif anchor == "right":
        x -= w
    cv2.putText(img, text, (int(x), int(y)), font, scale, color, thickness, cv2.LINE_AA)
    return w, h


# ----------------------------------------------------------------------- OpenCV
class TactileMapRenderer:
    """Fast OpenCV tactile map: ``render(forces, contact)`` -> (H, W, 3) uint8 RGB.

    ``height`` is the image height in pixels; the width follows from the
    hand's shape (plus a colour bar panel when ``colorbar``). Forces are
    clipped to ``[0, max_force]`` newtons for colouring; ``gamma`` < 1 makes
    the scale a power law (0.5: square root) so light touches show, the
    colour bar's ticks staying in newtons.
    """

    def __init__(
        self,
        hand: HandDescription,
        height: int = 360,
        max_force: float = DEFAULT_MAX_FORCE,
        cmap: str = DEFAULT_CMAP,
        layout: TactileLayout | None = None,
        outlines: bool = True,
        labels: bool = True,
        colorbar: bool = True,
        silhouette: bool = True,
        title: str | None = None,
        gamma: float = 1.0,
    ):
        if height < 32:
            raise ValueError("tactile map height must be at least 32 pixels")
        if not max_force > 0:
            raise ValueError("max_force must be positive")
        self.hand = hand
        self.layout = layout or cached_layout(hand)
        self.max_force = float(max_force)
        self.cmap = cmap
        if not gamma > 0:
            raise ValueError("gamma must be positive")
        self.gamma = float(gamma)
        self.lut = colormap_lut(cmap)
        # colour of a force, indexed by its linear fraction of max_force
        self._force_lut = self.lut[np.round(np.linspace(0, 1, LUT_STEPS) ** self.gamma * 255).astype(int)]
        self.height = int(height)
        lay = self.layout
        x0, y0, x1, y1 = lay.bounds
        top = int(round(0.075 * height)) if title else 0
        self.scale = (height - top) / (y1 - y0)  # pixels per metre
        map_w = int(np.ceil((x1 - x0) * self.scale))
        self.font_scale = max(0.28, min(0.6, height / 900))
        self.cbar_w = max(44, int(round(0.17 * height))) if colorbar else 0
        self.width = map_w + self.cbar_w
        self._top = top

        def to_px(p: np.ndarray) -> np.ndarray:
            p = np.asarray(p, dtype=np.float64)
            return np.stack([(p[..., 0] - x0) * self.scale, top + (y1 - p[..., 1]) * self.scale], -1)

        self._to_px = to_px
        bg = np.empty((self.height, self.width, 3), np.uint8)
        bg[:] = BACKGROUND
        sub = 8  # fixed-point bits for anti-aliased polygons
        for poly in lay.silhouette if silhouette else []:
            if len(poly) >= 3:
                cv2.fillPoly(bg, [np.round(to_px(poly) * (1 << sub)).astype(np.int32)], SILHOUETTE, cv2.LINE_AA, sub)
        self._outline_px = [np.round(to_px(p) * (1 << sub)).astype(np.int32) for p in lay.outlines]
        self._sub = sub
        self._thin = max(1, int(round(height / 500)))
        self._thick = max(2, int(round(height / 170)))
        polys = [p for p in self._outline_px if len(p) >= 3]
        cv2.fillPoly(bg, polys, PAD, cv2.LINE_AA, sub)
        if outlines:
            cv2.polylines(bg, [p for p in self._outline_px if len(p) >= 2], True, OUTLINE, self._thin, cv2.LINE_AA, sub)
        self._labels = labels
        self._label_px = self._place_labels(to_px(lay.label_anchor), lay.label_dir)
        label_mask = np.zeros((self.height, self.width), np.uint8)
        if labels:
            for s, text in enumerate(lay.labels):
                put_text(bg, text, self._label_px[s], self.font_scale, LABEL, 1, anchor="center")
                put_text(label_mask, text, self._label_px[s], self.font_scale, 255, 2, anchor="center")
        if title:
            put_text(bg, title, (6, top - max(3, top // 4)), self.font_scale * 1.1, TEXT, 1)

        # Which pixel shows which taxel: the nearest taxel centre, if the pixel
        # lies inside that taxel's square (drawn with a gap when taxels are
        # big enough on screen to show one).
        pitch_px = float(np.median(lay.pitch)) * self.scale
        # (1.15 when no gap: squares of a curved pad, squeezed by the
        # flattening, would otherwise leave hairline gaps inside the pad)
        fill = 0.82 if pitch_px >= 5 else 1.15
        sq = to_px(lay.taxel_squares(max(fill, 1.0)))
        lo = np.floor(sq.reshape(-1, 2).min(0)).astype(int)
        hi = np.ceil(sq.reshape(-1, 2).max(0)).astype(int)
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, [map_w - 1, self.height - 1])
        xs, ys = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        pix = np.stack([xs.ravel() + 0.5, ys.ravel() + 0.5], 1)
        metres = np.stack([x0 + pix[:, 0] / self.scale, y1 - (pix[:, 1] - top) / self.scale], 1)
        from scipy.spatial import cKDTree

        _, nearest = cKDTree(lay.pos).query(metres)
        d = metres - lay.pos[nearest]
        half = 0.5 * fill * lay.pitch[nearest]
        du = np.abs(np.einsum("ij,ij->i", d, lay.axis_u[nearest]))
        dv = np.abs(np.einsum("ij,ij->i", d, lay.axis_v[nearest]))
        # a pixel must always show something of a tiny taxel: at least the pixel
        # holding its centre
        inside = (du <= np.maximum(half, 0.5 / self.scale)) & (dv <= np.maximum(half, 0.5 / self.scale))
        flat = (ys.ravel() * self.width + xs.ravel())[inside]
        keep = label_mask.reshape(-1)[flat] == 0  # labels stay readable over taxels
        self._pix = flat[keep].astype(np.intp)
        self._tax = nearest[inside][keep].astype(np.intp)
        centre_px = np.clip(np.floor(to_px(lay.pos)).astype(int), 0, [map_w - 1, self.height - 1])
        centre_flat = centre_px[:, 1] * self.width + centre_px[:, 0]
        missing = np.setdiff1d(np.arange(lay.n_taxels), nearest[inside])
        if len(missing):
            self._pix = np.concatenate([self._pix, centre_flat[missing]])
            self._tax = np.concatenate([self._tax, missing])
        if colorbar:
            self._draw_colorbar(bg, map_w)
        self.background = bg

    def taxel_pixels(self) -> np.ndarray:
        """(N, 2) pixel (x, y) of every taxel's centre in the rendered image."""
        return self._to_px(self.layout.pos)

    def _place_labels(self, anchor_px: np.ndarray, direction: np.ndarray) -> np.ndarray:
        """Label centres: pushed from the outline along ``direction`` by half
        the text box (measured along that direction) plus a small gap."""
        out = np.zeros_like(anchor_px)
        d_px = np.stack([direction[:, 0], -direction[:, 1]], 1)  # y flips on screen
        for s, text in enumerate(self.layout.labels):
            (w, h), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, self.font_scale, 1)
            reach = abs(d_px[s, 0]) * w / 2 + abs(d_px[s, 1]) * h / 2 + 3 + self._thick
            out[s] = anchor_px[s] + d_px[s] * reach
        return out

    def _draw_colorbar(self, img: np.ndarray, x_left: int) -> None:
        h = self.height
        fs = self.font_scale
        top = self._top + int(0.14 * (h - self._top))
        bottom = h - int(0.10 * (h - self._top))
        bar_w = max(8, int(0.045 * h))
        x0 = x_left + max(4, int(0.02 * h))
        ramp = self.lut[np.linspace(255, 0, bottom - top).astype(int)]
        img[top:bottom, x0 : x0 + bar_w] = ramp[:, None, :]
        cv2.rectangle(img, (x0 - 1, top - 1), (x0 + bar_w, bottom), OUTLINE, 1)
        ticks = (0.0, 0.5, 1.0) if self.gamma >= 0.8 else (0.0, 0.1, 0.25, 0.5, 1.0)
        for frac in ticks:
            y = int(round(bottom - 1 - frac**self.gamma * (bottom - top - 1)))
            cv2.line(img, (x0 + bar_w, y), (x0 + bar_w + 3, y), LABEL, 1)
            put_text(img, _fmt_force(frac * self.max_force), (x0 + bar_w + 7, y + int(5 * fs / 0.4)), fs, LABEL)
        put_text(img, "|F| (N)", (x0 - 2, top - int(10 * fs / 0.4)), fs, LABEL)

    def render(self, forces: np.ndarray, contact: np.ndarray | None = None, out: np.ndarray | None = None) -> np.ndarray:
        """One map image. ``forces`` (N, 3) newtons or (N,) magnitudes;
        ``contact`` (S,) bool highlights those sensors' outlines."""
        mag = force_magnitude(forces)
        if mag.shape != (self.layout.n_taxels,):
            raise ValueError(f"forces must have shape ({self.layout.n_taxels}, 3) or ({self.layout.n_taxels},), got {np.shape(forces)}")
        idx = np.clip(mag * ((LUT_STEPS - 1) / self.max_force), 0, LUT_STEPS - 1).astype(np.intp)
        img = out if out is not None else np.empty_like(self.background)
        np.copyto(img, self.background)
        img.reshape(-1, 3)[self._pix] = self._force_lut[idx[self._tax]]
        if contact is not None:
            on = np.flatnonzero(np.asarray(contact, dtype=bool))
            if len(on):
                cv2.polylines(img, [self._outline_px[s] for s in on if len(self._outline_px[s]) >= 2], True, HIGHLIGHT, self._thick, cv2.LINE_AA, self._sub)
                if self._labels:
                    for s in on:
                        put_text(img, self.layout.labels[s], self._label_px[s], self.font_scale, HIGHLIGHT, 1 if self.height < 500 else 2, anchor="center")
        return img

    __call__ = render


def _fmt_force(v: float) -> str:
    return f"{v:.2f}".rstrip("0").rstrip(".") if v else "0"


_RENDERERS: dict[tuple, tuple[weakref.ref, TactileMapRenderer]] = {}


def render_tactile_map(
    hand: HandDescription,
    forces: np.ndarray,
    contact: np.ndarray | None = None,
    height: int = 360,
    max_force: float = DEFAULT_MAX_FORCE,
    cmap: str = DEFAULT_CMAP,
    **kwargs,
) -> np.ndarray:
    """The OpenCV map of one frame as an (height, W, 3) uint8 RGB image.

    The renderer for (hand, height, max_force, cmap, options) is built once and
    cached, so calling this per video frame is cheap. ``kwargs`` go to
    :class:`TactileMapRenderer` (``outlines``, ``labels``, ``colorbar``,
    ``silhouette``, ``title``).
    """
    def hashable(v):
        try:
            hash(v)
            return v
        except TypeError:  # e.g. a TactileLayout: keyed by identity
            return ("id", id(v))

    key = (id(hand), int(height), float(max_force), cmap, tuple(sorted((k, hashable(v)) for k, v in kwargs.items())))
    hit = _RENDERERS.get(key)
    if hit is None or hit[0]() is not hand:
        for k in [k for k, (ref, _) in _RENDERERS.items() if ref() is None]:
            del _RENDERERS[k]
        renderer = TactileMapRenderer(hand, height=height, max_force=max_force, cmap=cmap, **kwargs)
        _RENDERERS[key] = (weakref.ref(hand), renderer)
    else:
        renderer = hit[1]
    return renderer.render(forces, contact)


# ----------------------------------------------------------------------- matplotlib
def draw_tactile_map(
    ax,
    hand: HandDescription,
    forces: np.ndarray,
    contact: np.ndarray | None = None,
    max_force: float = DEFAULT_MAX_FORCE,
    cmap: str = DEFAULT_CMAP,
    layout: TactileLayout | None = None,
    outlines: bool = True,
    labels: bool = True,
    colorbar: bool = False,
    silhouette: bool = True,
    label_size: float = 6.0,
    background: bool = True,
    gamma: float = 1.0,
):
    """Draw the map onto a matplotlib ``Axes`` (units: millimetres, axes off).

    Options as for :class:`TactileMapRenderer` (``gamma`` < 1: power-law
    colour scale).

    Returns the taxels' ``PolyCollection`` (a ScalarMappable: pass it to
    ``fig.colorbar`` for a shared colour bar); ``colorbar=True`` adds one to
    this axes.
    """
    from matplotlib.collections import PolyCollection
    from matplotlib.colors import Normalize, PowerNorm

    lay = layout or cached_layout(hand)
    mag = force_magnitude(forces)
    if mag.shape != (lay.n_taxels,):
        raise ValueError(f"forces must have shape ({lay.n_taxels}, 3) or ({lay.n_taxels},), got {np.shape(forces)}")
    mm = 1e3
    # One collection per layer (adding many single patches is slow).
    def polys(items):
        return [p * mm for p in items if len(p) >= 3]

    if background:
        ax.set_facecolor(_rgb01(BACKGROUND))
    if silhouette and lay.silhouette:
        ax.add_collection(PolyCollection(polys(lay.silhouette), facecolors=[_rgb01(SILHOUETTE)], edgecolors="none", zorder=1))
    x0, y0, x1, y1 = lay.bounds
    ax.set_xlim(x0 * mm, x1 * mm)
    ax.set_ylim(y0 * mm, y1 * mm)
    ax.set_aspect("equal")
    # Taxels drawn with a gap where they are big enough on the page to show
    # one (the size of a taxel in output pixels, at the figure's dpi).
    try:
        box = ax.get_window_extent()
        px_per_m = min(box.width / (x1 - x0), box.height / (y1 - y0))
    except Exception:
        px_per_m = 0.0
    fill = 0.84 if float(np.median(lay.pitch)) * px_per_m >= 6 else 1.0
    ax.add_collection(PolyCollection(polys(lay.outlines), facecolors=[_rgb01(PAD)], edgecolors="none", zorder=1.5))
    coll = PolyCollection(
        lay.taxel_squares(fill) * mm,
        array=np.clip(mag, 0, max_force),
        cmap=cmap,
        norm=Normalize(0.0, max_force) if gamma == 1 else PowerNorm(gamma, 0.0, max_force),
        edgecolors="face" if fill == 1.0 else "none",  # no hairline seams between touching squares
        linewidths=0.15 if fill == 1.0 else 0.0,
        zorder=2,
    )
    ax.add_collection(coll)
    on = np.zeros(hand.n_sensors, bool) if contact is None else np.asarray(contact, dtype=bool)
    if outlines:
        quiet = polys([p for s, p in enumerate(lay.outlines) if not on[s]])
        if quiet:
            ax.add_collection(PolyCollection(quiet, facecolors="none", edgecolors=[_rgb01(OUTLINE)], linewidths=0.5, zorder=3))
    loud = polys([p for s, p in enumerate(lay.outlines) if on[s]])
    if loud:
        ax.add_collection(PolyCollection(loud, facecolors="none", edgecolors=[_rgb01(HIGHLIGHT)], linewidths=1.6, zorder=4))
    if labels:
        for s, text in enumerate(lay.labels):
            d = lay.label_dir[s]
            # push the text off the outline along d by about half its box (points)
            reach = abs(d[0]) * 0.35 * label_size * len(text) + abs(d[1]) * 0.6 * label_size + 1.5
            ax.annotate(
                text, xy=lay.label_anchor[s] * mm, xytext=(d[0] * reach, d[1] * reach), textcoords="offset points",
                ha="center", va="center", fontsize=label_size, annotation_clip=False,
                color=_rgb01(HIGHLIGHT if on[s] else LABEL), fontweight="bold" if on[s] else "normal", zorder=5,
            )
    ax.set_xticks([])
    ax.set_yticks([])
    for spine in ax.spines.values():
        spine.set_visible(False)
    if colorbar:
        cb = ax.figure.colorbar(coll, ax=ax, fraction=0.06, pad=0.02)
        cb.set_label("|F| per taxel (N)")
    return coll
