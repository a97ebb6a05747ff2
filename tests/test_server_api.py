"""The server's synchronous routes against a real uvicorn on loopback (with a token):
health, readiness, models, metrics, /v1/predict, /v1/reflex, the WebSocket stream,
token enforcement, OpenAPI and /docs, and the README's REST examples."""

from __future__ import annotations

import base64
import json
import re
import subprocess
import sys

import cv2
import httpx
import numpy as np
import pytest
from server_helpers import K5, ROOT, Server, frames, make_checkpoint, png

TOKEN = "test-token-123"


@pytest.fixture(scope="module")
def checkpoint(robot_hand, tmp_path_factory):
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "run", robot_hand)


@pytest.fixture(scope="module")
def server(checkpoint, tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("api") / "data", checkpoint, token=TOKEN, max_image_bytes=200_000, max_body_bytes=150_000).start()
    yield s
    s.stop()


def _files(imgs):
    return [("frames", (f"f{i}.png", png(im), "image/png")) for i, im in enumerate(imgs)]


def _b64(imgs):
    return [base64.b64encode(png(im)).decode() for im in imgs]


# ----------------------------------------------------------------------------- health, models
def test_health_ready_and_metrics(client):
    h = client.get("/v1/health")
    assert h.status_code == 200 and h.json()["status"] == "ok"
    r = client.get("/v1/ready").json()
    assert r["ready"] is True and r["model"] == "mtnet" and r["workers"] == 1
    assert set(r["jobs"]) == {"queued", "running", "done", "failed"}
    m = client.get("/v1/metrics").json()
    assert {"requests", "batches", "batch_sizes", "max_batch"} <= set(m["predict"])


def test_models_report_the_hand_and_geometry(client, robot_hand, checkpoint):
    (m,) = client.get("/v1/models").json()["models"]
    assert m["name"] == "mtnet" and m["k"] == K5 and (m["image_height"], m["image_width"]) == (24, 32)
    assert m["checkpoint"] == str(checkpoint) and m["fast_inference"] is False
    hand = m["hand"]
    assert hand["n_taxels"] == robot_hand.n_taxels == 1140 and hand["fingers"] == robot_hand.fingers
    assert hand["identity"] == robot_hand.identity() and hand["sensors"] == robot_hand.sensor_names
    assert client.get("/v1/models/mtnet").json() == m
    full = client.get("/v1/models/mtnet/hand").json()
    assert len(full["taxels"]["pos"]) == 1140
    r = client.get("/v1/models/amtnet")
    assert r.status_code == 404 and "no model 'amtnet'" in r.json()["detail"]


# ----------------------------------------------------------------------------- predict
def test_predict_multipart_equals_the_library(client, predictor, robot_hand):
    imgs = frames(K5, seed=1)
    r = client.post("/v1/predict", files=_files(imgs))
    assert r.status_code == 200, r.text
    d = r.json()
    expected = predictor.predict_window(imgs)
    forces = np.asarray(d["forces"])
    assert forces.shape == (1140, 3)
    assert np.allclose(forces, expected.forces[0], atol=1e-4)
    assert np.allclose([d["contact_prob"][s] for s in robot_hand.sensor_names], expected.contact_prob[0], atol=1e-5)
    mag = np.linalg.norm(expected.forces[0], axis=-1)
    for i, f in enumerate(robot_hand.fingers):
        assert d["finger_max"][f] == pytest.approx(mag[robot_hand.taxel_finger == i].max(), abs=1e-5)
    for i, s in enumerate(robot_hand.sensor_names):
        assert d["contact"][s] == bool(mag[robot_hand.taxel_sensor == i].max() > 0.05)
    assert d["batch"]["size"] >= 1 and d["batch"]["id"] >= 1


def test_fast_inference_server_predicts_like_the_library(checkpoint, predictor, tmp_path):
    # MTNET_FAST_INFERENCE compiles the encoder at start-up; one window then runs through it
    srv = Server(tmp_path / "data", checkpoint, fast_inference="true").start(wait=300)
    try:
        with srv.client() as c:
            assert c.get("/v1/models/mtnet").json()["fast_inference"] is True
            imgs = frames(K5, seed=4)
            r = c.post("/v1/predict", files=_files(imgs))
            assert r.status_code == 200, r.text
            expected = predictor.predict_window(imgs)
            assert np.allclose(r.json()["forces"], expected.forces[0], atol=2e-3 * max(1.0, np.abs(expected.forces).max()))
    finally:
        srv.stop()


def test_predict_json_base64_and_without_forces(client):
    imgs = frames(K5, seed=2)
    a = client.post("/v1/predict", json={"frames": _b64(imgs)}).json()
    b = client.post("/v1/predict", json={"frames": ["data:image/png;base64," + x for x in _b64(imgs)], "include_forces": False}).json()
    assert "forces" not in b and b["finger_max"] == pytest.approx(a["finger_max"])
    c = client.post("/v1/predict", files=_files(imgs), data={"include_forces": "false"}).json()
    assert "forces" not in c and c["contact_prob"] == pytest.approx(a["contact_prob"])
    d = client.post("/v1/predict", files=_files(imgs), data={"include_forces": "OFF"}).json()
    assert "forces" not in d
    r = client.post("/v1/predict", files=_files(imgs), data={"include_forces": "maybe"})
    assert r.status_code == 422 and "include_forces must be true or false, not 'maybe'" in r.json()["detail"]


def test_predict_resizes_frames_of_another_size_and_takes_jpeg(client):
    import cv2

    imgs = frames(K5, h=96, w=128)
    jpgs = [cv2.imencode(".jpg", im[..., ::-1])[1].tobytes() for im in imgs]
    r = client.post("/v1/predict", files=[("frames", (f"{i}.jpg", j, "image/jpeg")) for i, j in enumerate(jpgs)])
    assert r.status_code == 200, r.text


@pytest.mark.parametrize(
    "kind, body, status, message",
    [
        ("json", {"frames": "x"}, 422, "frames"),
        ("json", {"frames": []}, 422, f"a window is {K5} frames; got 0"),
        ("json", {"frames": ["aGVsbG8="] * K5}, 422, "does not decode as an image"),
        ("json", {"frames": ["%%%"] * K5}, 422, "not valid base64"),
        ("json", {"frames": ["aGVsbG8="] * K5, "colour": 1}, 422, "colour"),
        ("raw", b'{"frames": [', 422, "malformed JSON"),
        ("raw", b"[" * 5000 + b"]" * 5000, 422, "malformed JSON: nested too deeply"),  # a RecursionError, not a ValueError
        ("raw", b"[1, 2]", 422, "invalid request"),
        ("text", b"hello", 415, "application/json or multipart/form-data"),
    ],
)
def test_predict_bad_json_input(client, kind, body, status, message):
    if kind == "json":
        r = client.post("/v1/predict", json=body)
    elif kind == "raw":
        r = client.post("/v1/predict", content=body, headers={"content-type": "application/json"})
    else:
        r = client.post("/v1/predict", content=body, headers={"content-type": "text/plain"})
    assert r.status_code == status, r.text
    assert message in r.json()["detail"]


def test_predict_json_validation_errors_are_shaped_as_every_other_422(client):
    """/v1/predict reads its body by hand: its 422s had no `errors` list, and named fields without `body.`."""
    r = client.post("/v1/predict", json={"frames": [], "extra": 1})
    assert r.status_code == 422 and r.json()["detail"] == "invalid request: body.extra: Extra inputs are not permitted"
    assert r.json()["errors"] == [{"type": "extra_forbidden", "loc": ["body", "extra"], "msg": "Extra inputs are not permitted"}]
    reflex = client.post("/v1/reflex", json={"finger_max": [[0, 0]], "extra": 1}).json()
    assert set(reflex) == set(r.json()) == {"detail", "errors"}


def test_predict_bad_multipart_input(client):
    imgs = frames(K5)
    r = client.post("/v1/predict", files=_files(imgs[:3]))
    assert r.status_code == 422 and f"a window is {K5} frames; got 3" in r.json()["detail"]
    r = client.post("/v1/predict", files=_files(imgs) + _files(imgs[:1]))
    assert r.status_code == 422 and "got 6" in r.json()["detail"]
    bad = _files(imgs)
    bad[2] = ("frames", ("f2.png", b"not an image at all", "image/png"))
    r = client.post("/v1/predict", files=bad)
    assert r.status_code == 422 and "frame 2 does not decode" in r.json()["detail"]
    mixed = _files(imgs[:4]) + _files(frames(1, h=20, w=20))
    r = client.post("/v1/predict", files=mixed)
    assert r.status_code == 422 and "differ in size" in r.json()["detail"]
    r = client.post("/v1/predict", files={"other": ("a.png", png(imgs[0]), "image/png")})
    assert r.status_code == 422 and "no 'frames' field" in r.json()["detail"]
    r = client.post("/v1/predict", data={"frames": ["a"] * K5}, files={"x": ("a", b"1")})
    assert r.status_code == 422 and "image file, not text" in r.json()["detail"]
    # over the body limit of /v1/predict (max_image_bytes, 200 kB on this server): refused from the
    # declared length, naming that route's limit, not the 150 kB of other requests'
    r = client.post("/v1/predict", content=b"0" * 300_000, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "over 200000 bytes (0.2 MiB), the most this server accepts; the setting max_image_bytes, MTNET_MAX_IMAGE_BYTES, raises it" in r.json()["detail"]
    # and the server keeps serving
    assert client.post("/v1/predict", files=_files(imgs)).status_code == 200


# ----------------------------------------------------------------------------- reflex
def test_reflex_over_finger_curves(client):
    body = {"finger_max": [[0.0, 0.0], [0.3, 0.0], [0.5, 0.25], [0.0, 0.0]], "fps": 10, "fingers": ["index", "thumb"]}
    d = client.post("/v1/reflex", json=body).json()
    assert d["threshold"] == 0.2 and d["reset_s"] == 0.5 and d["frames"] == 4
    assert [(e["finger_name"], e["frame"], e["time"], e["force"], e["peak"]) for e in d["events"]] == [
        ("index", 1, 0.1, 0.3, 0.5),
        ("thumb", 2, 0.2, 0.25, 0.25),
    ]
    d = client.post("/v1/reflex", json={**body, "threshold": 0.4}).json()
    assert [e["frame"] for e in d["events"]] == [2]
    d = client.post("/v1/reflex", json={"finger_max": [[0.3], [0.0], [0.3]], "times": [0, 0.1, 1.0], "reset_s": 0.5}).json()
    assert [e["frame"] for e in d["events"]] == [0, 2] and d["fingers"] == ["finger0"]


def test_reflex_from_taxel_forces_of_the_models_hand(client, robot_hand):
    forces = np.zeros((3, robot_hand.n_taxels, 3))
    thumb = np.flatnonzero(robot_hand.taxel_finger == robot_hand.fingers.index("thumb"))[5]
    forces[1, thumb] = (0.3, -0.4, 0.0)  # |f| = 0.5 N; a vector's components are signed: accepted
    d = client.post("/v1/reflex", json={"forces": forces.tolist(), "fps": 30}).json()
    assert [(e["finger_name"], e["frame"]) for e in d["events"]] == [("thumb", 1)]
    assert d["events"][0]["force"] == pytest.approx(0.5) and len(d["finger_max"]) == 3
    mags = np.linalg.norm(forces, axis=-1)
    d2 = client.post("/v1/reflex", json={"magnitudes": mags.tolist()}).json()
    assert d2["events"] == d["events"]


@pytest.mark.parametrize(
    "body, message",
    [
        (b'{"finger_max": [[NaN, 0.1]], "fps": 30}', "finite"),
        (b'{"finger_max": [[Infinity]], "fps": 30}', "finite"),
        (b'{"finger_max": [[0.1]], "fps": 30, "threshold": NaN}', "finite"),
        (b'{"fps": 30}', "exactly one of"),
        (b'{"finger_max": [[0.1]], "magnitudes": [[0.1]]}', "exactly one of"),
        (b'{"finger_max": [[0.1, 0.2], [0.1]]}', "ragged"),
        (b'{"finger_max": []}', "non-empty"),
        (b'{"magnitudes": [[0.1, 0.2]]}', "1140 taxels"),
        (b'{"finger_max": [[0.1], [0.2]], "times": [0]}', "time stamps for"),
        (b'{"finger_max": [[0.1], [0.2]], "times": [1, 0]}', "must not decrease"),
        (b'{"finger_max": [[0.1]], "fps": -1}', "greater than 0"),
        (b'{"finger_max": [[0.1]], "fingers": ["a", "b"]}', "finger names"),
        (b'{"finger_max": [[0.1]], "fingers": []}', "0 finger names for 1 fingers"),  # not the default names
        (b'{"magnitudes": [[0.1]], "fingers": []}', "1140 taxels"),
        (b'{"finger_max": [[0.1], [0.2]], "times": [0, 1], "fps": 10}', "times or fps, not both"),
        (b'{"finger_max": [[0.1]]', "malformed JSON at character 22"),
        # FastAPI's own parse fails other than by syntax (its 400 "There was an error parsing the body")
        (b'{"finger_max": ' + b"[" * 5000 + b"]" * 5000 + b"}", "malformed JSON: nested too deeply"),
        (b'{"finger_max": [[0.1]], "fingers": ["\xff"]}', "malformed JSON: 'utf-8' codec can't decode byte 0xff"),
        (b'{"finger_max": [[true, 0.1]]}', "valid number"),  # no coercion: a boolean or a string is not a force
        (b'{"finger_max": [["0.3"]]}', "valid number"),
        # magnitudes are never negative (vectors' components may be), and each finger has its own name
        (b'{"finger_max": [[0.1, 0.2], [0.3, -0.2]], "fps": 30}', "body.finger_max.1.1: Input should be greater than or equal to 0"),
        (b'{"magnitudes": [[0.0, -1e-3]]}', "body.magnitudes.0.1: Input should be greater than or equal to 0"),
        (b'{"finger_max": [[0.3, 0.0, 0.1]], "fingers": ["index", "thumb", "index"]}', "fingers[2] 'index' repeats fingers[0]"),
    ],
)
def test_reflex_bad_input(client, body, message):
    r = client.post("/v1/reflex", content=body, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    assert message in r.json()["detail"]


def test_reflex_wants_json_and_uploads_refuse_unknown_fields(client):
    r = client.post("/v1/reflex", content=b'{"finger_max": [[0.3]]}', headers={"content-type": "text/plain"})
    assert r.status_code == 415 and "application/json" in r.json()["detail"]
    r = client.post("/v1/predict", files=_files(frames(K5)) + [("include_force", (None, "false"))])
    assert r.status_code == 422 and "unknown field(s) 'include_force'" in r.json()["detail"]
    r = client.post("/v1/predict", content=b"--xyz\r\ngarbage\r\n\r\n", headers={"content-type": "multipart/form-data; boundary=xyz"})
    assert r.status_code == 422 and "malformed multipart body" in r.json()["detail"]


def test_other_request_bodies_are_limited_too(client):
    big = json.dumps({"finger_max": [[0.1, 0.2, 0.3]] * 20_000}).encode()  # about 300 kB, over 150 kB
    r = client.post("/v1/reflex", content=big, headers={"content-type": "application/json"})
    assert r.status_code == 413 and "over 150000 bytes" in r.json()["detail"] and "MTNET_MAX_BODY_BYTES" in r.json()["detail"]

    def chunks():  # no Content-Length: the limit holds while the body streams in
        for i in range(0, len(big), 8192):
            yield big[i : i + 8192]

    r = client.post("/v1/reflex", content=chunks(), headers={"content-type": "application/json"})
    assert r.status_code == 413 and "over 150000 bytes" in r.json()["detail"]
    assert client.post("/v1/reflex", json={"finger_max": [[0.3]]}).status_code == 200


def test_the_default_body_limit_keeps_a_reflex_body_from_freezing_the_server(checkpoint, tmp_path):
    """A JSON body is parsed holding the GIL, so the whole server waits for it: under the old default
    (64 MiB) a 53 MB body of forces froze every page, 3D view and stream for 30 s. By default a body of
    forces over 8 MiB (some 250 frames) is now refused before it is read, and one under it still runs."""
    srv = Server(tmp_path / "data", checkpoint).start()  # the default settings
    try:
        with srv.client() as c:
            row = "[" + ",".join(["[0.123456,-0.012345,0.001234]"] * 1140) + "]"  # one frame, ~34 kB
            big = ('{"forces": [' + ",".join([row] * 280) + "]}").encode()  # 9.6 MB
            r = c.post("/v1/reflex", content=big, headers={"content-type": "application/json"})
            assert r.status_code == 413 and "MTNET_MAX_BODY_BYTES" in r.json()["detail"], r.text[:300]
            ok = ('{"forces": [' + ",".join([row] * 200) + "]}").encode()  # 6.9 MB
            r = c.post("/v1/reflex", content=ok, headers={"content-type": "application/json"})
            assert r.status_code == 200 and r.json()["frames"] == 200
    finally:
        srv.stop()


def test_a_small_file_that_expands_into_a_huge_image_is_refused_before_decoding(client, server):
    """A flat 5000 x 5000 PNG is about 80 kB, under max_image_bytes, and 75 MB once
    decoded: the header's size is judged first (413), over REST and the stream alike."""
    bomb = cv2.imencode(".png", np.full((5000, 5000, 3), 128, np.uint8))[1].tobytes()
    assert len(bomb) < 200_000
    files = _files(frames(K5 - 1)) + [("frames", ("big.png", bomb, "image/png"))]
    r = client.post("/v1/predict", files=files)
    assert r.status_code == 413, r.text
    detail = r.json()["detail"]
    assert "frame 4 is 5000x5000 (25.0 megapixels)" in detail and "max_image_pixels" in detail
    with _ws_connect(server) as ws:
        json.loads(ws.recv())  # hello
        ws.send(bomb)
        err = json.loads(ws.recv())
        assert err["type"] == "error" and "5000x5000" in err["detail"] and "MTNET_MAX_IMAGE_PIXELS" in err["detail"]


# ----------------------------------------------------------------------------- WebSocket
def _ws_connect(server, token=TOKEN):
    from websockets.sync.client import connect

    url = server.url.replace("http", "ws") + "/v1/stream" + (f"?token={token}" if token else "")
    return connect(url, open_timeout=30)


def test_websocket_stream_equals_the_streaming_predictor(server, predictor, robot_hand):
    imgs = frames(8, seed=4)
    expected = predictor.predict_video(imgs)
    with _ws_connect(server) as ws:
        hello = json.loads(ws.recv())
        assert hello["type"] == "hello" and hello["k"] == K5 and hello["fingers"] == robot_hand.fingers
        assert hello["threshold"] == 0.2 and hello["reset_s"] == 0.5
        outs = []
        for i, im in enumerate(imgs):
            if i % 2:
                ws.send(png(im))  # binary frame
            else:
                ws.send(json.dumps({"type": "frame", "image": _b64([im])[0], "t": i / 30}))
            outs.append(json.loads(ws.recv()))
        assert [o["type"] for o in outs] == ["prediction"] * 8
        assert [o["frame"] for o in outs] == list(range(8))
        assert [o["ready"] for o in outs] == [False] * (K5 - 1) + [True] * (8 - K5 + 1)
        assert all(o["finger_max"] is None for o in outs[: K5 - 1])
        assert outs[0]["motion"] == 0 and outs[1]["motion"] > 0
        for o, f in zip(outs[K5 - 1 :], expected.forces):
            mag = np.linalg.norm(f, axis=-1)
            for j, name in enumerate(robot_hand.fingers):
                assert o["finger_max"][name] == pytest.approx(mag[robot_hand.taxel_finger == j].max(), abs=1e-5)
        # a threshold below every finger's force: each finger flicks once, on the first ready frame
        ws.send(json.dumps({"type": "config", "threshold": 0.0, "forces": True}))
        assert json.loads(ws.recv()) == {"type": "config", "threshold": 0.0, "reset_s": 0.5, "forces": True}
        ws.send(png(imgs[0]))
        o = json.loads(ws.recv())
        assert {e["finger_name"] for e in o["events"]} == set(robot_hand.fingers)
        assert all(e["frame"] == 8 for e in o["events"]) and np.asarray(o["forces"]).shape == (1140, 3)
        ws.send(png(imgs[1]))
        assert json.loads(ws.recv())["events"] == []  # above threshold: no second flick
        # bad messages: an error each, and the stream goes on
        for bad in (b"not an image", "not json", json.dumps({"type": "dance"}), json.dumps([1]),
                    json.dumps({"type": "frame", "image": "%%"}), json.dumps({"type": "frame", "image": _b64(imgs[:1])[0], "t": "x"}),
                    json.dumps({"type": "config", "threshold": "high"}), json.dumps({"type": "config", "threshold": -1}),
                    json.dumps({"type": "config", "forces": "yes"})):  # fmt: skip
            ws.send(bad)
            err = json.loads(ws.recv())
            assert err["type"] == "error" and err["detail"]
        # a misspelt key is refused, not ignored (the threshold stays where it was either way)
        ws.send(json.dumps({"type": "config", "reflex_threshold": 0.3}))
        err = json.loads(ws.recv())
        assert err["type"] == "error" and "'reflex_threshold'" in err["detail"] and "threshold and reset_s" in err["detail"]
        ws.send(json.dumps({"type": "reset"}))
        assert json.loads(ws.recv()) == {"type": "reset"}
        ws.send(png(imgs[0]))
        o = json.loads(ws.recv())
        assert o["frame"] == 0 and o["ready"] is False


def test_websocket_messages_that_once_closed_the_stream_are_answered_as_errors(server):
    """Each of these raised past the stream's error handling (a RecursionError, an OverflowError)
    and dropped the connection; a base64 frame over max_image_bytes was decoded though a binary
    one was refused. Each is now an error message, and the stream goes on."""
    noise = np.random.default_rng(0).integers(0, 256, (300, 400, 3), dtype=np.uint8)
    big = png(noise)  # incompressible: over this server's max_image_bytes (200 kB), far under its pixel limit
    assert len(big) > 200_000
    huge = "1" + "0" * 400  # a JSON integer no float holds
    with _ws_connect(server) as ws:
        json.loads(ws.recv())  # hello
        for bad, words in [
            ("[" * 5000 + "]" * 5000, "malformed JSON message: nested too deeply"),
            ('{"type": "frame", "image": "%s", "t": %s}' % (_b64(frames(1))[0], huge), "'t' is an integer of 401 digits"),
            ('{"type": "config", "threshold": %s}' % huge, "'threshold' is an integer of 401 digits"),
            ('{"type": "config", "reset_s": -%s}' % huge, "'reset_s' is an integer of 401 digits"),
            (json.dumps({"type": "frame", "image": base64.b64encode(big).decode()}), f"frame 0 is {len(big)} bytes; an image is at most 200000 bytes"),
            (big, f"frame 0 is {len(big)} bytes; an image is at most 200000 bytes"),
        ]:  # fmt: skip
            ws.send(bad)
            err = json.loads(ws.recv())
            assert err["type"] == "error" and words in err["detail"], err
        ws.send(png(frames(1)[0]))
        o = json.loads(ws.recv())
        assert o["type"] == "prediction" and o["frame"] == 0


def test_websocket_frame_times_and_keys(server):
    """One frame with its own time, then frames without: each was refused naming a time the client never
    sent, until a reset; and a misspelt key ("time" for "t") was ignored, the frame timed by its index."""
    img = _b64(frames(1))[0]
    with _ws_connect(server) as ws:
        json.loads(ws.recv())  # hello
        ws.send(json.dumps({"type": "frame", "image": img, "t": 5.0}))
        assert json.loads(ws.recv())["t"] == 5.0
        ws.send(png(frames(1)[0]))  # binary: timed by its index, 1 / 30 s
        err = json.loads(ws.recv())
        assert err["type"] == "error" and "frame 1 has no time, so it is timed by its index (1 / 30 = 0.03333 s)" in err["detail"]
        assert 'once a frame gives its time ("t"), give every frame one, or send {"type": "reset"}' in err["detail"]
        ws.send(json.dumps({"type": "frame", "image": img, "t": 5.0}))  # the same time: not going back
        assert json.loads(ws.recv())["t"] == 5.0
        ws.send(json.dumps({"type": "frame", "image": img, "t": 4.0}))
        assert "frame time 4 s is before the last frame's 5 s: times must not go back" in json.loads(ws.recv())["detail"]
        for bad, says in ((json.dumps({"type": "frame", "image": img, "time": 6.0}), "unknown frame key 'time': a frame message holds image, t, type"),
                          (json.dumps({"type": "reset", "now": True}), "unknown reset key 'now'")):  # fmt: skip
            ws.send(bad)
            err = json.loads(ws.recv())
            assert err["type"] == "error" and says in err["detail"], err
        ws.send(json.dumps({"type": "reset"}))
        assert json.loads(ws.recv()) == {"type": "reset"}
        ws.send(png(frames(1)[0]))
        assert json.loads(ws.recv())["frame"] == 0


def test_a_method_a_path_does_not_answer_names_every_one_it_does(client):
    """A job's path answers GET and DELETE, from two routes: Starlette's 405 named the first's alone."""
    r = client.put("/v1/jobs/abc")
    assert r.status_code == 405 and r.json()["detail"] == "Method Not Allowed"
    assert r.headers["allow"] == "DELETE, GET"
    r = client.delete("/v1/health")
    assert r.status_code == 405 and r.headers["allow"] == "GET"


# ----------------------------------------------------------------------------- access
@pytest.mark.parametrize("path", ["/v1/health", "/v1/ready", "/v1/models", "/v1/jobs", "/v1/metrics", "/openapi.json", "/docs"])
def test_every_route_requires_the_token(server, path):
    r = httpx.get(server.url + path)
    assert r.status_code == 401 and "requires a token" in r.json()["detail"]
    assert r.headers["www-authenticate"] == "Bearer"
    r = httpx.get(server.url + path, headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 401 and r.json()["detail"] == "the token is wrong"
    r = httpx.get(server.url + path, headers={"Authorization": "Basic " + TOKEN})
    assert r.status_code == 401
    assert httpx.get(server.url + path, headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    assert httpx.get(server.url + path, params={"token": TOKEN}).status_code == 200


def test_the_token_stays_out_of_the_access_log():
    import logging

    from server.security import RedactTokenFilter

    rec = logging.LogRecord("uvicorn.access", logging.INFO, "", 0, '%s - "%s %s HTTP/%s" %d', ("1.2.3.4", "GET", "/docs?token=s3cret&x=1", "1.1", 200), None)
    RedactTokenFilter().filter(rec)
    assert "s3cret" not in rec.getMessage() and "token=***&x=1" in rec.getMessage()
    # the WebSocket lines (uvicorn.error), a percent-encoded name, the headers debug logging prints
    for name, msg, args in [
        ("uvicorn.error", '%s - "WebSocket %s" [accepted]', ("1.2.3.4", "/v1/stream?token=s3cret")),
        ("uvicorn.access", '%s - "%s %s HTTP/%s" %d', ("1.2.3.4", "GET", "/v1/health?tok%65n=s3cret", "1.1", 200)),
        ("uvicorn.error", "< %s: %s", ("authorization", "Bearer s3cret")),
        ("uvicorn.error", "< cookie: mtnet_token=s3cret", ()),
        ("uvicorn.error", "%s - ASGI scope=%s", ("1.2.3.4", {"headers": [(b"authorization", b"Bearer s3cret")]})),
        ("uvicorn.asgi", "ASGI [1] Started scope=%s", ({"query_string": b"token=s3cret", "headers": [(b"cookie", b"mtnet_token=s3cret")]},)),
        ("uvicorn.asgi", "ASGI [1] Send %s", ({"headers": [(b"set-cookie", b"mtnet_token=s3cret; HttpOnly")]},)),
    ]:
        rec = logging.LogRecord(name, logging.INFO, "", 0, msg, args, None)
        RedactTokenFilter().filter(rec)
        assert "s3cret" not in rec.getMessage() and "***" in rec.getMessage(), rec.getMessage()
    assert RedactTokenFilter.redact("/x?tokens=kept&a=1") == "/x?tokens=kept&a=1"
    for plain in ("cookie = request.cookies.get(COOKIE)", "the authorization: header was missing, see docs"):
        assert RedactTokenFilter.redact(plain) == plain  # free text that names a header stays as it is


def test_posts_require_the_token_too(server):
    imgs = frames(K5)
    assert httpx.post(server.url + "/v1/predict", files=_files(imgs)).status_code == 401
    assert httpx.post(server.url + "/v1/reflex", json={"finger_max": [[0.3]]}).status_code == 401
    assert httpx.post(server.url + "/v1/videos", files={"file": ("a.mp4", b"x")}).status_code == 401
    assert httpx.delete(server.url + "/v1/jobs/abc").status_code == 401


@pytest.mark.parametrize("token, detail", [(None, "requires a token"), ("nope", "the token is wrong")])
def test_websocket_requires_the_token(server, token, detail):
    from websockets.exceptions import ConnectionClosed

    with _ws_connect(server, token) as ws:
        msg = json.loads(ws.recv())
        assert msg["type"] == "error" and msg["status"] == 401 and detail in msg["detail"]
        with pytest.raises(ConnectionClosed) as exc:
            ws.recv()
        assert exc.value.rcvd.code == 1008


def test_refuses_to_start_off_loopback_without_a_token(checkpoint, tmp_path):
    res = subprocess.run(
        [sys.executable, "-m", "mtnet.cli", "serve", "--host", "0.0.0.0", "--port", "1", "--checkpoint", str(checkpoint), "--data-dir", str(tmp_path)],
        cwd=ROOT, capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert res.returncode != 0
    assert "refusing to serve on '0.0.0.0' without a token" in res.stderr


def test_start_up_errors_are_one_line_before_anything_is_served(checkpoint, tmp_path):
    """A checkpoint that does not load, or a data directory another server holds: `mtnet serve`
    and `mtnet demo` say so in one line and print no banner (inside uvicorn's start-up the
    same errors came as tracebacks after it)."""
    import fcntl
    import shutil

    junk = tmp_path / "junk"
    shutil.copytree(checkpoint, junk)
    (junk / "model.safetensors").write_bytes(b"\x00garbage" * 10)

    def cli(*args):
        return subprocess.run([sys.executable, "-m", "mtnet.cli", *args, "--port", "1"], cwd=ROOT, capture_output=True,
                              text=True, timeout=120, check=False)  # fmt: skip

    for command in ("serve", "demo"):
        res = cli(command, "--checkpoint", str(junk), "--data-dir", str(tmp_path / "d1"))
        assert res.returncode == 1, res.stderr
        assert "not a readable safetensors file" in res.stderr and "Traceback" not in res.stderr
        assert "http://" not in res.stderr and len(res.stderr.strip().splitlines()) == 1
    held = tmp_path / "held"
    held.mkdir()
    with open(held / "server.lock", "a+") as fh:  # as a running server holds it
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        res = cli("serve", "--checkpoint", str(checkpoint), "--data-dir", str(held))
    assert res.returncode == 1 and "another server is using the data directory" in res.stderr
    assert "Traceback" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_a_port_in_use_is_one_line_before_any_url_is_printed(checkpoint, tmp_path):
    """Another process on the port: the demo's URLs would lead to it, and
    uvicorn would only say errno 98 after them."""
    import socket

    with socket.socket() as held:
        held.bind(("127.0.0.1", 0))
        held.listen()
        port = held.getsockname()[1]
        for command in ("serve", "demo"):
            res = subprocess.run([sys.executable, "-m", "mtnet.cli", command, "--port", str(port), "--checkpoint", str(checkpoint),
                                  "--data-dir", str(tmp_path / command), *(["--no-browser"] if command == "demo" else [])],
                                 cwd=ROOT, capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
            assert res.returncode == 1, res.stderr
            assert f"port {port} on 127.0.0.1 is in use" in res.stderr and "--port N" in res.stderr
            assert "http://" not in res.stderr and len(res.stderr.strip().splitlines()) == 1


def test_settings_rules():
    from server.settings import Settings, is_loopback, load_settings

    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost") and is_loopback("127.5.5.5")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2") and not is_loopback("example.org")
    Settings(host="0.0.0.0", token="t").check_access()
    with pytest.raises(ValueError, match="without a token"):
        Settings(host="::").check_access()
    with pytest.raises(ValueError, match="not found"):
        load_settings("/nonexistent/settings.env")


def test_settings_file_environment_and_options(tmp_path, monkeypatch):
    from server.settings import load_settings

    f = tmp_path / "server.env"
    f.write_text("MTNET_PORT=9001\nMTNET_MAX_BATCH=3\nMTNET_WORKERS=2\n")
    monkeypatch.setenv("MTNET_WORKERS", "4")
    s = load_settings(f, port=9002)
    assert (s.port, s.max_batch, s.workers) == (9002, 3, 4)  # option > environment > file > default
    assert s.reflex_threshold == 0.2 and s.reflex_reset_s == 0.5
    # a wrong value names the setting and where it came from (pydantic's text named neither)
    monkeypatch.setenv("MTNET_WORKERS", "many")
    with pytest.raises(ValueError, match=r"setting workers 'many' \(MTNET_WORKERS in the environment\): Input should be a valid integer"):
        load_settings(f)
    monkeypatch.delenv("MTNET_WORKERS")
    f.write_text("MTNET_MAX_BATCH=0\n")
    with pytest.raises(ValueError, match=rf"setting max_batch '0' \(MTNET_MAX_BATCH in {re.escape(str(f))}\): Input should be greater"):
        load_settings(f)
    with pytest.raises(ValueError, match=r"setting port 70000 \(the command line\): Input should be less than or equal to 65535"):
        load_settings(None, port=70000)


def test_a_settings_file_naming_no_setting_is_refused(tmp_path):
    """pydantic ignores unknown names, so a misspelt setting started the server on its default."""
    from server.settings import load_settings

    f = tmp_path / "server.env"
    f.write_text("MTNET_MAX_BACH=4\n")
    with pytest.raises(ValueError, match=r"MTNET_MAX_BACH is not a setting \(did you mean MTNET_MAX_BATCH\?\)"):
        load_settings(f)
    f.write_text("max_batch=4\nMTNET_WORKERS=2\n")
    with pytest.raises(ValueError, match="max_batch needs the prefix: MTNET_MAX_BATCH"):
        load_settings(f)
    f.write_text("MTNET_BIND=0.0.0.0\n")  # nothing near it: no suggestion
    with pytest.raises(ValueError, match=r"MTNET_BIND is not a setting \(the settings"):
        load_settings(f)
    # other programs' names, comments, export lines and lower case are fine
    f.write_text("# the demo\nexport MTNET_PORT=9003\nCOMPOSE_PROJECT_NAME=x\nmtnet_max_batch=2\n")
    s = load_settings(f)
    assert (s.port, s.max_batch) == (9003, 2)


# ----------------------------------------------------------------------------- OpenAPI, docs
def test_openapi_is_complete_with_examples(client):
    spec = client.get("/openapi.json").json()
    paths = spec["paths"]
    for p in ["/v1/health", "/v1/ready", "/v1/models", "/v1/predict", "/v1/videos", "/v1/jobs", "/v1/jobs/{job_id}",
              "/v1/jobs/{job_id}/events", "/v1/jobs/{job_id}/result", "/v1/reflex", "/v1/metrics"]:  # fmt: skip
        assert p in paths, p
    body = paths["/v1/predict"]["post"]["requestBody"]["content"]
    assert {"application/json", "multipart/form-data"} <= set(body) and "example" in body["application/json"]
    assert "file" in paths["/v1/videos"]["post"]["requestBody"]["content"]["multipart/form-data"]["schema"]["properties"]
    for name in ("ReflexRequest", "ReflexResponse", "PredictResponse", "JobPublic"):
        assert "examples" in spec["components"]["schemas"][name], name
    assert spec["security"] and "bearer" in spec["components"]["securitySchemes"]
    html = client.get("/docs", params={"token": TOKEN}).text
    assert "swagger" in html.lower() and f"/openapi.json?token={TOKEN}" in html
    # the page's own files are served here (no CDN), and need the token like everything else
    for asset in re.findall(r'(?:src|href)="(/docs/static/[^"]+)"', html):
        assert httpx.get(client.base_url.join(asset)).status_code == 200, asset
    assert len(re.findall(r'"(/docs/static/[^"]+)"', html)) >= 2 and "cdn" not in html
    assert httpx.get(client.base_url.join("/docs/static/swagger-ui.css")).status_code == 401


def test_the_specs_examples_are_what_the_server_takes_and_answers(client):
    """The predict example's frames were "<base64 PNG>" ("Try it out" got a 422), and the reflex request
    example was answered with two events where the response example shows one."""
    spec = client.get("/openapi.json").json()
    example = spec["paths"]["/v1/predict"]["post"]["requestBody"]["content"]["application/json"]["example"]
    r = client.post("/v1/predict", json=example)
    assert r.status_code == 200, r.text
    schemas = spec["components"]["schemas"]
    r = client.post("/v1/reflex", json=schemas["ReflexRequest"]["examples"][0])
    assert r.status_code == 200, r.text
    answer, shown = r.json(), schemas["ReflexResponse"]["examples"][0]
    assert {k: answer[k] for k in shown} == shown


# ----------------------------------------------------------------------------- README
def _readme_section() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"^## REST API\n(.*?)(?=^## )", text, re.DOTALL | re.MULTILINE)
    assert m, "README has no '## REST API' section"
    return m.group(1)


def test_readme_curl_examples_run(server, tmp_path):
    blocks = re.findall(r"```sh\n(.*?)```", _readme_section(), re.DOTALL)
    assert blocks and any("curl" in b for b in blocks)
    for i, im in enumerate(frames(K5, seed=5)):
        (tmp_path / f"frame{i}.png").write_bytes(png(im))
    from helpers import write_mp4

    write_mp4(tmp_path / "clip.mp4", frames(12, seed=6))
    script = "set -euo pipefail\n" + "\n".join(blocks)
    env = {"PATH": "/usr/bin:/bin", "MTNET_URL": server.url, "MTNET_TOKEN": TOKEN}
    res = subprocess.run(["bash", "-c", script], check=False, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert '"finger_max"' in res.stdout and '"events"' in res.stdout


def test_readme_python_example_runs(server, tmp_path):
    blocks = re.findall(r"```python\n(.*?)```", _readme_section(), re.DOTALL)
    assert blocks
    for i, im in enumerate(frames(K5, seed=7)):
        (tmp_path / f"frame{i}.png").write_bytes(png(im))
    from helpers import write_mp4

    write_mp4(tmp_path / "clip.mp4", frames(12, seed=8))
    env = {"PATH": "/usr/bin:/bin", "MTNET_URL": server.url, "MTNET_TOKEN": TOKEN, "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, "-c", "\n".join(blocks)], check=False, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "thumb" in res.stdout


def test_serve_without_a_checkpoint_serves_the_shipped_demo_model(tmp_path):
    from mtnet.predict import demo_checkpoint

    srv = Server(tmp_path / "data", None).start()
    try:
        with srv.client() as c:
            (m,) = c.get("/v1/models").json()["models"]
            assert m["checkpoint"] == str(demo_checkpoint())
            assert (m["image_height"], m["image_width"]) == (120, 160) and m["hand"]["n_taxels"] == 1140
    finally:
        srv.stop()


def test_every_setting_is_documented():
    from server.settings import Settings

    doc = (ROOT / "docs" / "server.md").read_text()
    for name, field in Settings.model_fields.items():
        assert f"| `{name}` | `MTNET_{name.upper()}` | `{field.default}` |" in doc, name


def test_a_short_token_off_loopback_is_warned_of():
    from server.settings import Settings, weak_token_warning

    assert "1 character(s) long" in weak_token_warning(Settings(host="0.0.0.0", token="a"))
    assert weak_token_warning(Settings(host="0.0.0.0", token="x" * 16)) is None
    assert weak_token_warning(Settings(host="127.0.0.1", token="a")) is None  # loopback: a token is optional anyway


def test_openapi_documents_the_error_body_the_server_sends(client):
    spec = client.get("/openapi.json").json()
    assert "HTTPValidationError" not in json.dumps(spec)
    ref = {"$ref": "#/components/schemas/ErrorBody"}
    for path, ops in spec["paths"].items():
        for op in ops.values():
            assert "401" in op["responses"], path  # this server has a token
            for code, response in op["responses"].items():
                if code[0] in "45":
                    assert response["content"]["application/json"]["schema"] == ref, (path, code)
    r = client.get("/v1/jobs", params={"state": "bogus"})  # a real 422 has that shape
    assert r.status_code == 422 and isinstance(r.json()["detail"], str) and isinstance(r.json()["errors"], list)
