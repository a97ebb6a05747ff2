"""The viser side of the demo: one loopback viser server, one scene per browser tab, the replay export.

A browser tab picks a random *session* id and uses it twice:

* its viser iframe loads ``/viewer/s/SESSION/``; the proxy (``server/viewer/proxy.py``)
  connects upstream to ``ws://127.0.0.1:VISER/SESSION``, so the upstream request's path
  names the session and the new viser client is tied to it;
* its control WebSocket ``/viewer/control/SESSION`` says which job it shows and how its
  video plays (play at a time and rate, pause at a time, seek), or the live stream
  (``/v1/stream?viewer=SESSION``) feeds it.

Each session draws into its own ``client.scene``: each viewer's scene follows that
viewer's own playback. The playback clock of a session runs here, on the server: the page
says play/pause/seek (and resyncs about once a second), not the time 30 times a second,
and one drawing thread advances every playing session at 30 Hz, drawing a session only when
what it shows changes (its frame, a finger's flick, the arrows). Results are cached per job
(magnitudes and forces as float16), a few at a time.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mtnet.hand.description import HandDescription
from server.jobs.video import ResultDamaged
from server.viewer.scene import (
    HandGeometry,
    HandView,
    colour_index,
    flick_amounts,
    flick_levels,
    nice_scale,
)

log = logging.getLogger("server.viewer")

FPS = 30.0
MAX_SESSIONS = 256
IDLE_S = 60.0  # a session without any open socket is forgotten after this
CACHE_BYTES = 512 * 1024 * 1024  # job results held for the viewers (~9 kB a frame: colour indices, float16 forces)
LIVE_SCALE_N = 0.25  # the colour scale's top on the Live page (the page's bars use the same)
EXPORT_MAX_FRAMES = 900  # a standalone replay holds at most this many frames (~8 kB each); longer results are strided
ARROW_MODES = ("off", "top", "all")
MAX_RATE = 16.0  # playback rates above this are refused (a browser plays 0.0625-16x)


def _quiet_viser(viser, host: str):
    """A viser server on ``host`` and a free port, without its start-up banner (its loopback
    URL is not one a user should open: the demo's URL is the FastAPI server's)."""
    import contextlib
    import io

    with contextlib.redirect_stdout(io.StringIO()):
        return viser.ViserServer(host=host, port=0, verbose=False)


class ViewerError(ValueError):
    """A request the viewer cannot serve; the message says why, in words for the page."""


@dataclass
class JobFrames:
    """What the viewer needs of a job's result."""

    job: str
    magnitude: np.ndarray  # (T, N) uint16 colour indices (scene.colour_index at scale_max), computed once
    forces: np.ndarray  # (T, N, 3) float16, for the arrows
    events: list[dict]
    fingers: list[str]
    scale_max: float
    duration_s: float

    @property
    def nbytes(self) -> int:
        return self.magnitude.nbytes + self.forces.nbytes

    def frame(self, t: float) -> int:
        return int(np.clip(round(t * FPS), 0, len(self.magnitude) - 1))


def load_job_frames(job: str, result: dict, hand: HandDescription) -> JobFrames:
    meta = result["meta"]
    # Jobs outlive the model that made them: a server restarted with a checkpoint for another hand
    # would colour its taxels with forces predicted for the other hand's (wrong, or an error deep in
    # viser when the counts differ). Results from before meta recorded the hand are checked by count.
    identity = hand.identity()
    made_for = meta.get("hand_identity")
    if (made_for is not None and made_for != identity) or result["forces"].shape[1] != hand.n_taxels:
        raise ViewerError(
            f"job {job} was predicted for hand {made_for or '(not recorded)'} ({result['forces'].shape[1]} taxels), "
            f"but this server serves hand {hand.name!r} ({identity}, {hand.n_taxels} taxels): to see it in 3D, "
            "serve the model that made it again (--checkpoint), or run the video again on this one")
    forces = result["forces"].astype(np.float32)
    mag = np.linalg.norm(forces, axis=-1)
    peak = float(np.nanpercentile(mag, 99.9)) if np.isfinite(mag).any() else 0.0
    scale = nice_scale(peak)
    return JobFrames(job, colour_index(mag, scale), forces.astype(np.float16), meta["reflex"]["events"], meta["fingers"],
                     scale, float(meta["duration_s"]))  # fmt: skip


@dataclass
class Session:
    id: str
    view: HandView | None = None
    client_id: int | None = None
    controls: int = 0  # open control WebSockets
    job: JobFrames | None = None
    # the playback clock: at monotonic time ``at`` the video was at ``t`` seconds, and plays on at
    # ``rate`` if ``playing``. One tuple, replaced whole: the drawing thread reads it without a lock
    clock: tuple[float, float, bool, float] = (0.0, 0.0, False, 1.0)
    arrows: str = "off"
    live_events: list[dict] = field(default_factory=list)
    live_source: object = None  # the reflex state machine that fired ``live_events`` (a stream's, until its reset)
    updates: int = 0  # frames drawn into the scene
    drawn: tuple | None = None  # what the scene shows: (view, job, frame, flick levels, arrows); None: draw anew
    frame: int | None = None  # the frame index last drawn
    touched: float = field(default_factory=time.monotonic)
    lock: threading.Lock = field(default_factory=threading.Lock)  # one frame drawn at a time

    @property
    def t(self) -> float:
        return self.time_at(time.monotonic())

    @property
    def playing(self) -> bool:
        return self.clock[2]

    @property
    def rate(self) -> float:
        return self.clock[3]

    def time_at(self, now: float, clock: tuple | None = None) -> float:
        """The video's time at monotonic time ``now``, by the session's clock (held at the job's end)."""
        t, at, playing, rate = self.clock if clock is None else clock
        if playing:
            t += max(0.0, now - at) * rate
        jf = self.job
        return min(t, jf.duration_s) if jf is not None else t

    def set_clock(self, t: float, playing: bool, rate: float | None = None) -> None:
        self.clock = (float(t), time.monotonic(), bool(playing), self.clock[3] if rate is None else float(rate))


class Viewer:
    def __init__(self, hand: HandDescription, load_result, host: str = "127.0.0.1"):
        """``load_result(job_id) -> dict`` reads a job's result (``server.jobs.video.load_result``)."""
        self.geom = HandGeometry(hand)
        self.load_result = load_result
        self.host = host
        self.server = None
        self.sessions: dict[str, Session] = {}
        self.cache: OrderedDict[str, JobFrames] = OrderedDict()
        self.lock = threading.RLock()
        self.export_lock = threading.Lock()
        self._export_server = None
        # playback frames are drawn by one thread: at each tick of a 30 Hz clock it draws every
        # playing session whose frame has moved on, and at once any session a control message
        # marked (a seek, a pause, the arrows); a session marked again before it is drawn is drawn
        # once, at its latest time, and a thread that falls behind skips ticks instead of queueing
        self._dirty: set[str] = set()
        self._wake = threading.Event()
        self._stopping = False
        self._thread: threading.Thread | None = None

    # ------------------------------------------------------------ lifecycle
    def start(self) -> None:
        import viser

        # loopback only, port chosen by the OS: reached through the authenticated proxy, never directly
        self.server = _quiet_viser(viser, self.host)
        self.server.on_client_connect(self._connected)
        self.server.on_client_disconnect(self._disconnected)
        # the drawing thread, viser's event loop and the server's hand frames to each other: with
        # Python's default 5 ms GIL switch interval each hand-off can wait that long
        import sys

        sys.setswitchinterval(0.0005)
        self._stopping = False
        self._thread = threading.Thread(target=self._draw_loop, name="viewer-draw", daemon=True)
        self._thread.start()

    def _draw_loop(self) -> None:
        tick = 1.0 / FPS
        next_tick = time.monotonic()
        while not self._stopping:
            with self.lock:
                playing = any(s.playing and s.view is not None and s.job is not None for s in self.sessions.values())
            self._wake.wait(max(0.0, next_tick - time.monotonic()) if playing else 0.5)
            now = time.monotonic()
            ticked = playing and now >= next_tick
            clock = now
            if ticked:
                # the tick's own time, on a fixed 30 Hz grid: a playing session at rate 1 moves on by
                # exactly one frame a tick, however late the thread wakes; ticks it missed are skipped
                clock = next_tick + math.floor((now - next_tick) / tick) * tick
                next_tick = clock + tick
            elif not playing:
                next_tick = now
            with self.lock:
                self._wake.clear()
                batch, self._dirty = self._dirty, set()
                sessions = [s for sid, s in self.sessions.items() if sid in batch or (ticked and s.playing)]
            for s in sessions:
                try:
                    self.render(s, clock if s.id not in batch else max(clock, now))
                except Exception:  # one tab's failure must not stop the others' drawing
                    log.exception("drawing the 3D view of session %s failed", s.id)

    def request_render(self, s: Session) -> None:
        with self.lock:
            self._dirty.add(s.id)
        self._wake.set()

    @property
    def port(self) -> int:
        return self.server.get_port()

    def stop(self) -> None:
        self._stopping = True
        self._wake.set()
        if self._thread is not None:
            self._thread.join(5)
        for s in (self.server, self._export_server):
            if s is not None:
                s.stop()
        self.server = self._export_server = None

    # ------------------------------------------------------------ sessions
    def session(self, sid: str) -> Session:
        with self.lock:
            s = self.sessions.get(sid)
            if s is None:
                self._forget_idle()
                if len(self.sessions) >= MAX_SESSIONS:
                    raise ViewerError(f"the server already shows {MAX_SESSIONS} 3D views; close a tab and reload")
                s = self.sessions[sid] = Session(sid)
            s.touched = time.monotonic()
            return s

    def _forget_idle(self) -> None:
        # a session with neither its 3D view nor its control socket open for a while is gone
        # (the grace period covers a tab whose two sockets are still connecting, or reconnecting)
        old = time.monotonic() - IDLE_S
        for sid in [k for k, s in self.sessions.items() if s.client_id is None and s.controls == 0 and s.touched < old]:
            del self.sessions[sid]

    def _session_of_client(self, client) -> str | None:
        # The upstream request path carries the session (the proxy connects to /SESSION).
        # viser keeps each live connection by client id; its request is websockets' own object.
        conn = self.server._websock_server._live_connections.get(client.client_id)
        path = getattr(getattr(conn, "request", None), "path", "") or ""
        sid = path.split("?")[0].strip("/")
        return sid or None

    def _connected(self, client) -> None:
        sid = self._session_of_client(client)
        if sid is None:
            return
        try:
            s = self.session(sid)
        except ViewerError as exc:
            # at the session limit this tab gets no scene: without a word its iframe stays empty,
            # so say why inside it (the panel is left open; a notification shows over the canvas)
            client.gui.configure_theme(show_logo=False, show_share_button=False)
            client.add_notification("The 3D view is not shown", str(exc), with_close_button=False, color="red")
            return
        with self.lock:
            s.client_id = client.client_id
        # the page has its own controls: viser's panel starts minimised
        client.gui.configure_theme(show_logo=False, show_share_button=False)
        client.gui.main_panel.minimize()
        view = HandView(client.scene, self.geom, s.job.scale_max if s.job else LIVE_SCALE_N, atomic=client.atomic)
        with self.lock:
            s.view, s.drawn = view, None
        self.request_render(s)

    def _disconnected(self, client) -> None:
        with self.lock:
            for s in self.sessions.values():
                if s.client_id == client.client_id:
                    s.view, s.client_id = None, None

    def control_opened(self, sid: str) -> Session:
        s = self.session(sid)
        with self.lock:
            s.controls += 1
        return s

    def control_closed(self, s: Session) -> None:
        with self.lock:
            s.controls = max(0, s.controls - 1)

    # ------------------------------------------------------------ playback
    def job_frames(self, job_id: str) -> JobFrames:
        with self.lock:
            jf = self.cache.get(job_id)
            if jf is not None:
                self.cache.move_to_end(job_id)
                return jf
        try:
            result = self.load_result(job_id)
        except ResultDamaged as exc:  # said to the tab (and the replay's request), not a traceback
            raise ViewerError(str(exc)) from None
        jf = load_job_frames(job_id, result, self.geom.hand)
        with self.lock:
            self.cache[job_id] = jf
            while sum(j.nbytes for j in self.cache.values()) > CACHE_BYTES and len(self.cache) > 1:
                self.cache.popitem(last=False)
        return jf

    def forget_job(self, job_id: str) -> None:
        """A deleted job: its frames leave the cache, and the views that show it stop playing it
        (they keep their last picture; the page is told when it asks for the job again)."""
        with self.lock:
            self.cache.pop(job_id, None)
            for s in self.sessions.values():
                if s.job is not None and s.job.job == job_id:
                    s.job, s.drawn = None, None
                    s.set_clock(0.0, False)

    def show_job(self, s: Session, job_id: str) -> JobFrames:
        jf = self.job_frames(job_id)
        s.job, s.live_events, s.drawn = jf, [], None
        s.set_clock(0.0, False)
        if s.view is not None:
            with s.lock:
                s.view.set_scale(jf.scale_max)
        self.request_render(s)
        return jf

    def seek(self, s: Session, t: float, playing: bool | None = None) -> None:
        """The video is at ``t``; it plays on (at the session's rate) if ``playing``, None: as it was."""
        s.set_clock(t, s.playing if playing is None else playing)
        self.request_render(s)

    def play(self, s: Session, t: float, rate: float = 1.0) -> None:
        if not (math.isfinite(rate) and 0.0 < rate <= MAX_RATE):
            raise ViewerError(f"'rate' must be a number above 0 and at most {MAX_RATE:g}")
        s.set_clock(t, True, rate)
        self.request_render(s)

    def pause(self, s: Session, t: float) -> None:
        s.set_clock(t, False)
        self.request_render(s)

    def set_arrows(self, s: Session, mode: str) -> None:
        if mode not in ARROW_MODES:
            raise ViewerError(f"arrows must be one of {', '.join(ARROW_MODES)}")
        s.arrows = mode
        self.request_render(s)

    def render(self, s: Session, now: float | None = None) -> None:
        """Draw the session's frame at monotonic time ``now`` (default: now), unless the scene shows it already."""
        with s.lock:
            view, jf = s.view, s.job
            if view is None or jf is None:
                return
            clock = s.clock
            t = s.time_at(time.monotonic() if now is None else now, clock)
            playing = clock[2]
            if playing and t >= jf.duration_s:  # the clock reached the end: the video has ended
                if s.clock is clock:  # (unless a control message has just set it)
                    s.clock = (jf.duration_s, time.monotonic(), False, clock[3])
                playing = False
            i = jf.frame(t)
            mode = s.arrows
            if mode == "top" and not playing:
                mode = "all"  # paused: every taxel's arrow (too costly at 30 Hz)
            flick = flick_amounts(jf.events, jf.fingers, t)
            key = (id(view), id(jf), i, flick_levels(flick).tobytes(), mode)
            if key == s.drawn:
                return  # the same picture: nothing to send
            forces = jf.forces[i].astype(np.float32) if mode != "off" else None
            view.show(jf.magnitude[i], flick, forces, mode)
            s.drawn, s.frame = key, i
            s.updates += 1

    def state(self, s: Session) -> dict:
        """Where the session's playback is, and what its scene shows (for tests and diagnostics)."""
        return {"type": "state", "t": round(s.t, 4), "playing": s.playing, "rate": s.rate, "frame": s.frame,
                "updates": s.updates, "job": s.job.job if s.job else None, "viewer": s.view is not None,
                "flick": s.view.flick_levels if s.view is not None else None}  # fmt: skip

    def show_live(self, sid: str, forces: np.ndarray | None, events: list[dict], t: float, source: object = None) -> None:
        """One frame of a live stream (``forces`` None before the first full window); ``source``: the
        reflex state machine whose ``events`` these are."""
        with self.lock:
            s = self.sessions.get(sid)
        if s is None or s.view is None:
            return
        s.job, s.drawn = None, None
        if source is not s.live_source:
            # another stream, or this one after a reset: its clock starts again, and a flick kept from
            # before (at 5 s, say) would be drawn again when the new clock passes that time
            s.live_events, s.live_source = [], source
        s.live_events = [e for e in s.live_events + list(events) if t - float(e["time"]) < 1.0]
        n = self.geom.hand.n_taxels
        mag = np.full(n, np.nan, np.float32) if forces is None else np.linalg.norm(forces, axis=-1)
        with s.lock:
            if s.view is None:
                return
            s.view.show(mag, flick_amounts(s.live_events, self.geom.hand.fingers, t), forces,
                        "top" if s.arrows != "off" else "off")  # fmt: skip
            s.updates += 1

    # ------------------------------------------------------------ export
    def export_html(self, job_id: str, out: Path) -> Path:
        """The job's replay as one standalone HTML file (viser's recording and its client), written atomically."""
        import viser

        from mtnet.io import atomic_path

        jf = self.job_frames(job_id)
        t_total = len(jf.magnitude)
        step = max(1, int(np.ceil(t_total / EXPORT_MAX_FRAMES)))
        with self.export_lock:
            if self._export_server is None:
                self._export_server = _quiet_viser(viser, "127.0.0.1")
            srv = self._export_server
            srv.scene.reset()
            view = HandView(srv.scene, self.geom, jf.scale_max, atomic=srv.atomic)
            rec = srv.get_scene_serializer()
            for i in range(0, t_total, step):
                t = i / FPS
                view.show(jf.magnitude[i], flick_amounts(jf.events, jf.fingers, t))
                rec.insert_sleep(step / FPS)
            html = rec.as_html()
            srv.scene.reset()
        with atomic_path(out) as tmp:
            Path(tmp).write_text(html, encoding="utf-8")
        return out
