"""The demo's server side without a browser: pages and static files, the token cookie, the viewer's
control protocol, the viser proxy's handshake, the standalone replay, and the scene's colours and flicks."""

from __future__ import annotations

import base64
import contextlib
import json
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
import websockets.sync.client as ws_client
from helpers import two_sensor_hand, write_mp4
from server_helpers import K5, Server, frames, make_checkpoint, png, wait_for

TOKEN = "webui-token-1"


@pytest.fixture(scope="module")
def checkpoint(robot_hand, tmp_path_factory):
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "run", robot_hand)


@pytest.fixture(scope="module")
def server(checkpoint, tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("webui") / "data", checkpoint, token=TOKEN).start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def done_job(client, tmp_path_factory):
    video = write_mp4(tmp_path_factory.mktemp("v") / "clip.mp4", frames(40), fps=30, lossless=True)
    with open(video, "rb") as fh:
        r = client.post("/v1/videos", files={"file": ("clip.mp4", fh, "video/mp4")}, data={"reflex_threshold": "0.01"})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    wait_for(lambda: client.get(f"/v1/jobs/{job_id}").json()["state"] in ("done", "failed"), "the job finishes")
    assert client.get(f"/v1/jobs/{job_id}").json()["state"] == "done"
    return job_id


def _run_video(client, path, n: int = 40) -> str:
    """A job of an n-frame clip, run to its end -> its id."""
    video = write_mp4(path, frames(n), fps=30, lossless=True)
    with open(video, "rb") as fh:
        r = client.post("/v1/videos", files={"file": ("clip.mp4", fh, "video/mp4")})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]
    wait_for(lambda: client.get(f"/v1/jobs/{job_id}").json()["state"] in ("done", "failed"), "the job finishes")
    assert client.get(f"/v1/jobs/{job_id}").json()["state"] == "done"
    return job_id


def _ws(server, path, **kw):
    return ws_client.connect(server.url.replace("http", "ws") + path, open_timeout=30, **kw)


# ----------------------------------------------------------------------------- pages and the token
def test_pages_need_the_token_and_a_browser_gets_it_as_a_cookie(server):
    bare = httpx.Client(base_url=server.url, timeout=30)
    r = bare.get("/", headers={"Accept": "text/html"})
    assert r.status_code == 401 and r.headers["content-type"].startswith("text/html")
    assert "needs its access token" in r.text and "mtnet demo" in r.text
    assert bare.get("/v1/jobs").json()["detail"].startswith("this server requires a token")
    assert "The token in this link is wrong" in bare.get("/?token=nope", headers={"Accept": "text/html"}).text
    r = bare.get(f"/?token={TOKEN}")
    assert r.status_code == 200 and "<title>Mirror Touch: predict</title>" in r.text
    cookie = r.headers["set-cookie"]
    # Lax: a link to a result followed from another site (a chat) carries it; that site's POSTs and sockets do not
    assert cookie.startswith(f"mtnet_token={TOKEN};") and "HttpOnly" in cookie and "SameSite=Lax" in cookie
    # the cookie alone opens everything a page asks for: sub-requests, the Live page, the viser client
    jar = httpx.Client(base_url=server.url, timeout=30, cookies={"mtnet_token": TOKEN})
    for path in ("/live", "/static/predict.js", "/static/vendor/uPlot.iife.min.js", "/static/samples/samples.json",
                 "/v1/jobs", "/viewer/s/abcdefgh12/"):  # fmt: skip
        assert jar.get(path).status_code == 200, path
    assert "set-cookie" not in jar.get("/live").headers  # set only from ?token=
    assert "Secure" not in cookie  # plain http on loopback: a Secure cookie would never come back
    assert httpx.get(server.url + "/live", cookies={"mtnet_token": "wrong"}).status_code == 401


def test_the_token_cookie_is_secure_over_https():
    """Behind a TLS proxy the cookie lacked Secure: a later plain-http request to the host carried the token in the clear."""
    from starlette.applications import Starlette
    from starlette.responses import PlainTextResponse
    from starlette.routing import Route
    from starlette.testclient import TestClient

    from server.security import TokenMiddleware

    inner = Starlette(routes=[Route("/", lambda request: PlainTextResponse("ok"))])
    for https, base, secure in ((True, "http://testserver", True), (False, "https://testserver", True), (False, "http://testserver", False)):
        with TestClient(TokenMiddleware(inner, TOKEN, https=https), base_url=base) as c:
            cookie = c.get(f"/?token={TOKEN}").headers["set-cookie"]
            assert cookie.startswith(f"mtnet_token={TOKEN};") and ("; Secure" in cookie) == secure, (https, base, cookie)


def test_a_websocket_with_the_cookie_alone_must_come_from_this_servers_pages(server):
    """A WebSocket handshake is a GET, which a SameSite=Lax cookie does not keep from every other site
    (and no SameSite keeps from another port of the same host): a socket that has only the cookie must
    come from a page of this server (its Origin), or from a program (no Origin)."""
    host = server.url.removeprefix("http://")
    cookie = {"Cookie": f"mtnet_token={TOKEN}"}
    for path in ("/v1/stream", "/viewer/control/abcdefgh56"):
        for origin in ("http://chat.example", f"http://{host.split(':')[0]}:1", "null"):
            with _ws(server, path, additional_headers=cookie, origin=origin) as w:
                m = json.loads(w.recv(timeout=30))
                assert m["type"] == "error" and m["status"] == 403 and "another site" in m["detail"], (path, origin, m)
                with pytest.raises(Exception):  # noqa: B017 - closed with 1008
                    w.recv(timeout=30)
    # the pages' own sockets, a program's, and one that carries the token itself work
    for kw in ({"additional_headers": cookie, "origin": server.url}, {"additional_headers": cookie}):
        with _ws(server, "/v1/stream", **kw) as w:
            assert json.loads(w.recv(timeout=30))["type"] == "hello", kw
    with _ws(server, f"/v1/stream?token={TOKEN}", origin="http://chat.example") as w:
        assert json.loads(w.recv(timeout=30))["type"] == "hello"


def test_the_samples_list_says_what_the_page_must_know_of_the_server(server):
    info = httpx.get(server.url + "/static/samples/samples.json", headers=server.headers, timeout=30).json()["server"]
    assert info["token"] is True  # the page then says that a result's link needs the share link
    assert info["max_upload_bytes"] == 200 * 2**20 and info["max_upload_mb"] == 200.0
    # a model of the built-in hand, which the clips film, but not the shipped one (whose hints the pages then
    # hide); a model of another hand has the samples hidden too (test_webui_browser)
    assert info["samples_fit_model"] is True and info["shipped_model"] is False and info["model_hand"] == "mtnet-default-robot-hand"


def test_the_samples_listed_are_there(server):
    c = httpx.Client(base_url=server.url, headers=server.headers, timeout=30)
    clips = c.get("/static/samples/samples.json").json()["clips"]
    assert len(clips) >= 1
    for clip in clips:
        r = c.get("/static/samples/" + clip["file"])
        assert r.status_code == 200 and r.content[4:8] == b"ftyp" and len(r.content) < 200_000


def test_websockets_without_the_token_are_refused(server):
    for path in ("/viewer/control/abcdefgh12", "/viewer/s/abcdefgh12", "/v1/stream"):
        with _ws(server, path) as w:
            assert json.loads(w.recv())["status"] == 401
            with pytest.raises(Exception):  # noqa: B017 - closed with 1008
                w.recv()


def test_the_viser_proxy_speaks_viser_and_needs_its_subprotocol(server):
    import viser

    cookie = {"Cookie": f"mtnet_token={TOKEN}"}
    with _ws(server, "/viewer/s/abcdefgh12", additional_headers=cookie, subprotocols=[f"viser-v{viser.__version__}"], max_size=None) as w:
        assert w.subprotocol == f"viser-v{viser.__version__}"
        assert len(w.recv(timeout=30)) > 0  # viser's first messages (the scene) arrive through the proxy
    with _ws(server, "/viewer/s/abcdefgh12", additional_headers=cookie, subprotocols=["viser-v0.0.0"]) as w, \
            pytest.raises(Exception):  # noqa: B017 - viser closes a version mismatch (1002)
        while True:
            w.recv(timeout=30)


def _upstream_connections(pid: int, port: int) -> int:
    """The process's open TCP connections to its own listening ports other than ``port`` (the server's):
    the proxy's connections to the loopback viser servers."""
    import os

    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            link = os.readlink(fd)
        except OSError:  # closed meanwhile
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    rows = [line.split() for line in Path(f"/proc/{pid}/net/tcp").read_text().splitlines()[1:]]
    mine = [(int(r[1].split(":")[1], 16), int(r[2].split(":")[1], 16), r[3]) for r in rows if r[9] in inodes]
    listening = {local for local, _, st in mine if st == "0A"} - {port}
    return sum(1 for _, remote, st in mine if st == "01" and remote in listening)  # 01: established


def test_a_browser_gone_before_the_proxys_answer_leaves_no_viser_connection_open(server):
    """The proxy connects to viser before it accepts the browser's socket; when the browser had gone by
    then, the accept raised and the connection to viser stayed open for the life of the server."""
    import socket

    import viser

    wait_for(lambda: _upstream_connections(server.proc.pid, server.port) == 0, "earlier tests' views are closed", limit=30)
    request = (f"GET /viewer/s/gonebefore12?token={TOKEN} HTTP/1.1\r\nHost: 127.0.0.1:{server.port}\r\n"
               "Upgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n"
               f"Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: viser-v{viser.__version__}\r\n\r\n").encode()  # fmt: skip
    for _ in range(5):
        with socket.create_connection(("127.0.0.1", server.port)) as c:
            c.sendall(request)  # and gone at once, before the server's answer
    time.sleep(2)  # the server connects upstream (milliseconds), then finds the browser gone
    wait_for(lambda: _upstream_connections(server.proc.pid, server.port) == 0, "no connection to viser is left", limit=15)


def test_a_view_over_the_session_limit_says_why_in_its_scene(checkpoint, tmp_path):
    """At 256 sessions a new tab's viser client got no scene and no word: an empty frame. It now gets a
    notification that says why, inside the frame."""
    import viser

    from server.viewer.bridge import MAX_SESSIONS

    s = Server(tmp_path / "data", checkpoint, token=TOKEN).start()  # its own: the sessions stay for a minute
    try:
        auth = {"Authorization": f"Bearer {TOKEN}"}
        for i in range(MAX_SESSIONS):  # each control socket makes a session, kept after it closes
            with _ws(s, f"/viewer/control/full{i:08d}", additional_headers=auth):
                pass
        with _ws(s, "/viewer/control/onemore1234", additional_headers=auth) as w:
            m = json.loads(w.recv(timeout=30))
            assert m["type"] == "error" and f"already shows {MAX_SESSIONS} 3D views" in m["detail"], m
        with _ws(s, "/viewer/s/onemore1234", additional_headers=auth, subprotocols=[f"viser-v{viser.__version__}"],
                 max_size=None) as w:  # fmt: skip
            w.send(_camera_message())  # viser counts the client as connected from then on
            said = []
            deadline = time.monotonic() + 30
            while not said and time.monotonic() < deadline:
                with contextlib.suppress(TimeoutError):
                    said += [x["props"] for x in _viser_messages(w.recv(timeout=1)) if x["type"].startswith("Notification")]
            assert said and said[0]["body"] == m["detail"], said
    finally:
        s.stop()


WEBUI = Path(__file__).resolve().parents[1] / "webui"


def _elements(page: str) -> list[dict]:
    """Every element of a page as {"tag", "attrs", "text", "within"}: the words it shows (its children's
    included) and the elements it lies in, itself first."""
    from html.parser import HTMLParser

    void = {"input", "meta", "link", "br", "img", "source", "hr"}

    class Parser(HTMLParser):
        def __init__(self):
            super().__init__()
            self.out, self.open = [], []

        def handle_starttag(self, tag, attrs):
            el = {"tag": tag, "attrs": dict(attrs), "text": ""}
            el["within"] = [el, *reversed(self.open)]
            self.out.append(el)
            if tag not in void:
                self.open.append(el)

        def handle_endtag(self, tag):
            while self.open and self.open.pop()["tag"] != tag:
                pass

        def handle_data(self, data):
            for el in self.open:
                el["text"] += data

    p = Parser()
    p.feed((WEBUI / page).read_text())
    return p.out


def test_the_pages_controls_are_real_and_named_by_what_they_show():
    """What axe-core found on the pages: a drop zone and a label acting as buttons (Space opened no file chooser,
    and their names were not their visible words), a header cell without words, progress bars without a name."""
    for page, chooser in (("index.html", "choose-file"), ("live.html", "clip-button")):
        els = _elements(page)
        # no made-up buttons: a real <button> opens the file chooser, from Space too
        assert not [e for e in els if e["attrs"].get("role") == "button"], page
        assert not [e for e in els if e["tag"] == "label" and "tabindex" in e["attrs"]], page
        assert [e["tag"] for e in els if e["attrs"].get("id") == chooser] == ["button"], page
        for e in els:
            if e["tag"] == "th":
                assert e["text"].strip(), f"{page}: an empty table header"
            if e["tag"] == "progress":
                assert e["attrs"].get("aria-label") or e["attrs"].get("aria-labelledby"), f"{page}: a progress bar without a name"
            if "aria-label" in e["attrs"] and e["text"].strip():  # a name, where given, begins with the words shown
                assert e["attrs"]["aria-label"].lower().startswith(e["text"].strip().lower()), (page, e["attrs"])


def test_the_pages_say_their_phases_in_polite_live_regions():
    """Progress and completion are said to a screen reader, but not each frame count: those lie outside the regions."""
    for page, inside, outside in (("index.html", ["upload-verb", "upload-note", "job-stage"], ["job-frames", "upload-progress"]),
                                  ("live.html", ["status"], ["status-detail", "latency", "rate"])):  # fmt: skip
        regions = lambda e: [w for w in e["within"] if w["attrs"].get("role") == "status" or w["attrs"].get("aria-live") == "polite"]
        live = {e["attrs"].get("id") for e in _elements(page) if regions(e)}
        assert set(inside) <= live and not set(outside) & live, (page, live)


# ----------------------------------------------------------------------------- playback control
def test_control_messages_and_their_errors(server, done_job):
    with _ws(server, "/viewer/control/abcdefgh34", additional_headers={"Authorization": f"Bearer {TOKEN}"}) as w:
        w.send(json.dumps({"type": "job", "job": done_job}))
        m = json.loads(w.recv(timeout=60))
        assert m["type"] == "job" and m["frames"] == 40 and m["scale_max"] > 0
        w.send(json.dumps({"type": "time", "t": 0.5, "playing": True}))  # no answer: a fire-and-forget update
        w.send(json.dumps({"type": "arrows", "mode": "top"}))
        assert json.loads(w.recv(timeout=30)) == {"type": "arrows", "mode": "top"}
        for bad, words in [({"type": "job", "job": "nope"}, "no job"), ({"type": "time", "t": -1}, "seconds"),
                           ({"type": "arrows", "mode": "sideways"}, "arrows must be"), ({"type": "dance"}, "unknown"),
                           ("not json", "JSON")]:  # fmt: skip
            w.send(bad if isinstance(bad, str) else json.dumps(bad))
            m = json.loads(w.recv(timeout=30))
            assert m["type"] == "error" and words in m["detail"], m


def _camera_message() -> bytes:
    """A browser's first message on the viser socket (viser counts a client as connected from then on)."""
    import msgspec
    from viser import _messages

    msg = _messages.ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.0, 0.0, 3.0), fov=1.0, near=0.01, far=100.0,
                                        image_height=480, image_width=640, look_at=(0.0, 0.0, 0.0), up_direction=(0.0, 1.0, 0.0))  # fmt: skip
    return msgspec.msgpack.encode(msg.as_serializable_dict())


def _viser_messages(frame: bytes) -> list[dict]:
    """The messages in one of viser's frames (viser/infra/_infra.py: two sizes, then zstd-compressed msgpack)."""
    import msgspec
    import zstandard

    size, compressed = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + compressed], max_output_size=size)
    return msgspec.msgpack.decode(inner)["messages"]


class _Tab:
    """What a browser tab of the Predict page holds: the viser socket (drained in a thread, as a browser
    reads it) and the control socket, for one session."""

    def __init__(self, server, sid: str, job: str):
        import threading

        import viser

        self.scene = _ws(server, f"/viewer/s/{sid}", additional_headers={"Cookie": f"mtnet_token={TOKEN}"},
                         subprotocols=[f"viser-v{viser.__version__}"], max_size=None)  # fmt: skip
        self.scene.recv(timeout=30)
        self.scene.send(_camera_message())
        self.received = 0
        threading.Thread(target=self._drain, daemon=True).start()
        self.ctl = _ws(server, f"/viewer/control/{sid}", additional_headers={"Authorization": f"Bearer {TOKEN}"})
        self.ctl.send(json.dumps({"type": "job", "job": job}))
        assert json.loads(self.ctl.recv(timeout=60))["type"] == "job"
        wait_for(lambda: self.state()["frame"] == 0, "the first frame is drawn", limit=60)

    def _drain(self):
        import contextlib

        with contextlib.suppress(Exception):  # until the socket is closed
            while True:
                self.scene.recv()
                self.received += 1

    def send(self, **msg):
        self.ctl.send(json.dumps(msg))

    def state(self) -> dict:
        self.send(type="state")
        m = json.loads(self.ctl.recv(timeout=30))
        assert m["type"] == "state", m
        return m

    def close(self):
        self.ctl.close()
        self.scene.close()


def test_the_server_runs_each_viewers_playback_clock(server, done_job):
    """play / pause / seek: a playing session's frame moves on with no message from its page, a paused one
    stays, each session follows its own clock, the clock stops at the video's end; the older "time" works."""
    a, b = _Tab(server, "clockA12345", done_job), _Tab(server, "clockB12345", done_job)  # the job: 40 frames, 1.33 s
    try:
        b.send(type="pause", t=0.5)
        wait_for(lambda: b.state()["frame"] == 15, "B shows its paused frame")
        a.send(type="play", t=0.0, rate=1.0)
        wait_for(lambda: a.state()["frame"] >= 3, "A's frame moves on by itself")
        f1 = a.state()["frame"]
        wait_for(lambda: a.state()["frame"] > f1, "and on", limit=10)
        assert a.state()["playing"] is True
        sb = b.state()
        assert sb["frame"] == 15 and sb["playing"] is False  # B's own clock: paused
        a.send(type="pause", t=0.2)
        wait_for(lambda: a.state()["frame"] == 6, "A paused at 0.2 s")
        def quiet(seconds=0.3):  # the paused frame's own update may still be on its way (viser sends in 1/60 s windows)
            before = a.received
            time.sleep(seconds)
            return a.received == before

        wait_for(quiet, "the paused frame's own update has arrived", limit=30)
        updates, received = a.state()["updates"], a.received
        time.sleep(0.5)
        s = a.state()
        assert s["frame"] == 6 and s["updates"] == updates and s["playing"] is False  # paused: nothing drawn
        assert a.received == received  # and nothing sent to the page
        a.send(type="seek", t=1.0)  # paused as it was
        wait_for(lambda: a.state()["frame"] == 30, "a seek while paused")
        assert a.state()["playing"] is False
        a.send(type="play", t=0.0, rate=2.0)
        wait_for(lambda: a.state()["playing"] is False, "the clock stops at the end of the video", limit=20)
        s = a.state()
        assert s["frame"] == 39 and s["rate"] == 2.0 and s["t"] == pytest.approx(1.3333, abs=0.01)
        a.send(type="seek", t=0.5)
        wait_for(lambda: a.state()["frame"] == 15, "a seek after the end")
        a.send(type="time", t=0.8, playing=False)  # the older form
        wait_for(lambda: a.state()["frame"] == 24, "a time message sets the clock")
        for bad, words in [({"type": "play", "t": 0, "rate": 0}, "'rate'"), ({"type": "play", "t": 0, "rate": "x"}, "'rate'"),
                           ({"type": "pause"}, "seconds"), ({"type": "seek", "t": float("inf")}, "seconds")]:  # fmt: skip
            a.ctl.send(json.dumps(bad))
            m = json.loads(a.ctl.recv(timeout=30))
            assert m["type"] == "error" and words in m["detail"], (bad, m)
    finally:
        a.close()
        b.close()


def test_a_live_views_flicks_are_its_streams_own(server):
    """The Live page's 3D view draws the flicks of the stream that feeds it. A new stream (Start again,
    another file) or a reset starts its clock at 0 again: a flick kept from the stream before, at 5 s,
    was drawn again when the new one passed 5 s, a flick the reflex never fired."""
    import contextlib
    import threading

    import viser

    sid = "liveflick123"
    scene = _ws(server, f"/viewer/s/{sid}", additional_headers={"Cookie": f"mtnet_token={TOKEN}"},
                subprotocols=[f"viser-v{viser.__version__}"], max_size=None)  # fmt: skip
    ctl = _ws(server, f"/viewer/control/{sid}", additional_headers={"Authorization": f"Bearer {TOKEN}"})

    def drain():
        with contextlib.suppress(Exception):
            while True:
                scene.recv()

    def state():
        ctl.send(json.dumps({"type": "state"}))
        return json.loads(ctl.recv(timeout=30))

    def stream(threshold, times):
        """One stream into this tab's view: its events, and the view's flick pose after each frame."""
        events, poses = [], []
        with _ws(server, f"/v1/stream?viewer={sid}", additional_headers={"Authorization": f"Bearer {TOKEN}"}) as w:
            json.loads(w.recv(timeout=30))  # hello
            w.send(json.dumps({"type": "config", "threshold": threshold}))
            assert json.loads(w.recv(timeout=30))["type"] == "config"
            for img, t in zip(frames(len(times), seed=3), times):
                w.send(json.dumps({"type": "frame", "image": base64.b64encode(png(img)).decode(), "t": t}))
                m = json.loads(w.recv(timeout=60))
                assert m["type"] == "prediction", m
                events += m["events"]
                poses.append(state()["flick"])
        return events, poses

    try:
        scene.recv(timeout=30)
        scene.send(_camera_message())
        threading.Thread(target=drain, daemon=True).start()
        wait_for(lambda: state()["viewer"], "the tab's 3D view is connected", limit=60)
        times = [4.8 + 0.04 * i for i in range(K5)]  # the K-th frame, the first predicted, fires at threshold 0
        events, poses = stream(0.0, [*times, times[-1] + 0.1])
        assert events and events[0]["time"] == pytest.approx(times[-1])
        assert max(poses[-1]) > 0  # 0.1 s into its flick: the finger is curled
        # the next stream fires nothing; its clock passes the old flick's time
        events, poses = stream(1000.0, [0.0, times[-1] + 0.1])
        assert events == [] and poses == [[0, 0, 0, 0], [0, 0, 0, 0]]
    finally:
        ctl.close()
        scene.close()


def test_a_deleted_job_leaves_the_3d_views(server, client, tmp_path):
    """Deleting a job removes it for everyone: a tab playing it stops, and its frames leave the
    viewer's cache (they stayed, up to 512 MiB of deleted results, and open views played on)."""
    video = write_mp4(tmp_path / "clip.mp4", frames(20), fps=30, lossless=True)
    with open(video, "rb") as fh:
        job_id = client.post("/v1/videos", files={"file": ("clip.mp4", fh, "video/mp4")}).json()["id"]
    wait_for(lambda: client.get(f"/v1/jobs/{job_id}").json()["state"] == "done", "the job is done")
    tab = _Tab(server, "deleted1234", job_id)
    try:
        tab.send(type="play", t=0.0, rate=0.25)
        wait_for(lambda: tab.state()["frame"] >= 1, "it plays")
        assert client.delete(f"/v1/jobs/{job_id}").status_code == 204
        wait_for(lambda: tab.state()["job"] is None, "the view lets go of the deleted job", limit=10)
        assert tab.state()["playing"] is False
        tab.send(type="job", job=job_id)
        m = json.loads(tab.ctl.recv(timeout=30))
        assert m["type"] == "error" and "deleted" in m["detail"]
    finally:
        tab.close()


def test_a_job_predicted_for_another_hand_is_not_drawn_on_this_one(robot_hand, tmp_path):
    """Jobs outlive the model that made them: a server restarted with a model for another hand drew an
    old job's forces on its own hand's taxels without a word (wrong colours for a hand of as many taxels,
    a 500 for one of fewer). The 3D view and the replay now say which hand the job was for and what to
    do; the result itself, drawn on no hand, is still the job's own record."""
    from mtnet.hand.description import HandDescription

    d = robot_hand.to_dict()
    d["taxels"]["pos"] = [[x, y, z + 0.001] for x, y, z in d["taxels"]["pos"]]
    moved = HandDescription.from_dict(d)  # as many taxels, the same name: only its identity differs
    data = tmp_path / "data"
    jobs = {}
    for i, hand in enumerate((moved, two_sensor_hand(robot_hand))):
        first = Server(data, make_checkpoint(tmp_path / f"run{i}", hand), token=TOKEN).start()
        try:
            with first.client() as c:
                jobs[hand.identity()] = _run_video(c, tmp_path / "clip.mp4", 20)
        finally:
            first.stop()
    s = Server(data, None, token=TOKEN).start()  # the shipped demo model: the default robot hand
    try:
        for identity, job_id in jobs.items():
            with s.client() as c:
                r = c.get(f"/v1/jobs/{job_id}/replay.html")
                assert r.status_code == 409, r.text
                detail = r.json()["detail"]
                assert f"predicted for hand {identity}" in detail and robot_hand.identity() in detail, detail
                assert "serve the model that made it again" in detail and "run the video again" in detail
                assert not (data / "jobs" / job_id / "replay.html").exists()
                res = c.get(f"/v1/jobs/{job_id}/result")
                assert res.status_code == 200 and res.json()["meta"]["hand_identity"] == identity
            with _ws(s, "/viewer/control/otherhand12", additional_headers={"Authorization": f"Bearer {TOKEN}"}) as w:
                w.send(json.dumps({"type": "job", "job": job_id}))
                assert json.loads(w.recv(timeout=60)) == {"type": "error", "detail": detail}
                w.send(json.dumps({"type": "state"}))
                assert json.loads(w.recv(timeout=30))["job"] is None
    finally:
        s.stop()


def test_job_video_and_standalone_replay(server, done_job):
    c = httpx.Client(base_url=server.url, headers=server.headers, timeout=120)
    v = c.get(f"/v1/jobs/{done_job}/video")
    assert v.status_code == 200 and v.headers["content-type"] == "video/mp4"
    part = c.get(f"/v1/jobs/{done_job}/video", headers={"Range": "bytes=0-99"})
    assert part.status_code == 206 and len(part.content) == 100  # the browser can seek
    head = c.head(f"/v1/jobs/{done_job}/video")  # a player may probe first
    assert head.status_code == 200 and head.headers["content-length"] == str(len(v.content)) and head.content == b""
    r = c.get(f"/v1/jobs/{done_job}/replay.html")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    assert "attachment" in r.headers["content-disposition"]
    html = r.text
    assert html.lstrip().lower().startswith("<!doctype html") and len(html) > 500_000  # viser's client + the recording
    assert 'src="http' not in html and "href=\"http" not in html  # no script or style to fetch at play time
    assert c.get("/v1/jobs/nope/replay.html").status_code == 404
    assert c.get("/v1/jobs/nope/video").status_code == 404


def test_a_job_deleted_while_its_replay_is_made_answers_404_and_leaves_nothing(server, client, tmp_path):
    """Exports run one at a time. A job deleted while its replay waited for its turn (or was being
    recorded) had the replay written into its removed directory, made again for it, and answered."""
    import threading
    from concurrent.futures import ThreadPoolExecutor

    busy, gone = _run_video(client, tmp_path / "busy.mp4", 150), _run_video(client, tmp_path / "gone.mp4", 20)
    n_ahead = 24
    clients = [server.client() for _ in range(n_ahead)]
    for c in clients:  # connected beforehand: the requests ahead all arrive before the first export ends,
        assert c.get("/v1/health").status_code == 200  # so each of them records its own (one after the other)
    start = threading.Barrier(n_ahead)

    def replay(c, job_id):
        start.wait()
        return c.get(f"/v1/jobs/{job_id}/replay.html")

    try:
        with ThreadPoolExecutor(n_ahead + 1) as pool:
            ahead = [pool.submit(replay, c, busy) for c in clients]  # seconds of exports, one at a time
            time.sleep(0.5)
            behind = pool.submit(lambda: client.get(f"/v1/jobs/{gone}/replay.html"))  # waits for its turn
            time.sleep(0.5)
            with server.client() as other:
                assert other.delete(f"/v1/jobs/{gone}").status_code == 204
            # the test's premise: the deleted job's replay was still waiting (or being recorded)
            assert not behind.done(), f"the replay was made before the deletion: {behind.result().status_code}"
            r = behind.result()
            assert all(f.result().status_code == 200 for f in ahead)
    finally:
        for c in clients:
            c.close()
    assert r.status_code == 404 and "deleted" in r.json()["detail"], r.text
    assert not (server.data_dir / "jobs" / gone).exists()


# ----------------------------------------------------------------------------- the scene itself
def test_colours_scale_and_flicks(robot_hand):
    from server.viewer import scene as sc

    c = sc.colours(np.array([0.0, 0.25, 0.5, 2.0, np.nan]), 0.5)
    assert (c[0] == sc.LUT[0]).all() and (c[2] == sc.LUT[255]).all() and (c[3] == sc.LUT[255]).all()
    assert (c[4] == 150).all()  # no prediction: grey
    assert sc.LUT[0].sum() > sc.LUT[255].sum()  # pale for no force, dark red for the most
    assert [sc.nice_scale(x) for x in (0.0, 0.11, 0.3, 0.7, 3.2)] == [0.1, 0.2, 0.5, 1.0, 5.0]
    ev = [{"time": 1.0, "finger": 2, "finger_name": "ring", "force": 0.3, "peak": 0.4}]
    assert sc.flick_amounts(ev, robot_hand.fingers, 0.9).tolist() == [0, 0, 0, 0]
    mid = sc.flick_amounts(ev, robot_hand.fingers, 1.0 + 0.35 / 2)
    assert mid[2] == pytest.approx(1.0) and mid[[0, 1, 3]].tolist() == [0, 0, 0]
    geom = sc.HandGeometry(robot_hand)
    rest = geom.link_poses(geom.pose(np.zeros(4)))
    flicked = geom.link_poses(geom.pose(mid))
    moved = {k for k in rest if not np.allclose(rest[k][1], flicked[k][1]) or not np.allclose(rest[k][0], flicked[k][0])}
    assert moved and all(k.startswith("ring_") for k in moved)  # only the ring finger moves
    f = sc.world_forces(np.array([[1.0, 0.0, 0.0]]), robot_hand.taxel_normal[:1], robot_hand.taxel_shear_u[:1])
    assert np.allclose(f, robot_hand.taxel_normal[:1])


def _demo_token_at(data_dir, start, out):
    from server.demo import demo_token

    start.wait()
    out.put(demo_token(data_dir))


def test_demos_started_at_one_instant_share_one_token(tmp_path):
    """Each demo made a token and wrote it over the other's: a demo printed a link whose token the file
    (and so the demo after a restart) no longer had. Now the first one written is the one all of them use."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    data_dir = tmp_path / "data"
    start, out = ctx.Barrier(6), ctx.Queue()
    procs = [ctx.Process(target=_demo_token_at, args=(data_dir, start, out)) for _ in range(6)]
    for p in procs:
        p.start()
    tokens = [out.get(timeout=120) for _ in procs]  # the old code: 6 tokens of 6
    for p in procs:
        p.join(60)
    assert len(set(tokens)) == 1, tokens
    assert (data_dir / "demo-token").read_text().strip() == tokens[0]
    assert [p.name for p in data_dir.iterdir()] == ["demo-token"]  # no temporary file left


def test_demo_token_is_kept_and_urls_carry_it(tmp_path):
    from server.demo import demo_token, demo_urls

    t1 = demo_token(tmp_path)
    assert len(t1) >= 32 and demo_token(tmp_path) == t1
    assert (tmp_path / "demo-token").stat().st_mode & 0o777 == 0o600
    assert demo_urls("127.0.0.1", 8000, None) == [("Predict", "http://127.0.0.1:8000/"), ("Live", "http://127.0.0.1:8000/live")]
    urls = dict(demo_urls("0.0.0.0", 8000, t1))
    assert urls["Predict"] == f"http://127.0.0.1:8000/?token={t1}" and urls["Live"].endswith(f"/live?token={t1}")


def test_hand_view_sends_only_what_changed_and_draws_arrows(robot_hand):
    """A HandView on a real (client-less) viser server: colours, flick rotations and arrows."""
    import contextlib
    import io

    import viser

    from server.viewer import scene as sc

    with contextlib.redirect_stdout(io.StringIO()):
        srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        geom = sc.HandGeometry(robot_hand)
        view = sc.HandView(srv.scene, geom, 0.5)
        n = robot_hand.n_taxels
        mag = np.zeros(n, np.float32)
        mag[:10] = 0.5
        view.show(mag, np.zeros(4))
        assert (view.taxels.colors[:10] == sc.LUT[255]).all() and (view.taxels.colors[10:] == sc.LUT[0]).all()
        before = view.taxels.colors
        view.show(sc.colour_index(mag, 0.5), np.zeros(4))  # the same frame, as indices: nothing is sent again
        assert view.taxels.colors is before
        ring = geom.flick_links[2]
        rest = {i: np.array(view.nodes[i].wxyz) for i in ring}
        pts = np.array(view.taxels.points)
        view.show(mag, np.array([0, 0, 1.0, 0]))
        assert all(not np.allclose(view.nodes[i].wxyz, rest[i]) for i in ring)
        moved = np.flatnonzero(np.abs(np.array(view.taxels.points) - pts).max(axis=1) > 1e-6)
        assert len(moved) and set(robot_hand.taxel_finger[moved]) == {2}  # only the ring finger's taxels moved
        forces = np.zeros((n, 3), np.float32)
        forces[:40, 0] = np.linspace(0.05, 0.5, 40)
        view.show(mag, np.zeros(4), forces, "top")
        assert view.arrows is not None and len(view.arrows.points) == sc.ARROWS_TOP
        view.show(mag, np.zeros(4), forces, "all")
        assert len(view.arrows.points) == 40
        view.show(mag, np.zeros(4), forces, "off")
        assert view.arrows is None
    finally:
        srv.stop()
