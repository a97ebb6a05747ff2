"""Video jobs against a real uvicorn on loopback: upload, progress as server-sent events,
results as JSON/NPZ/CSV, list and delete, bad videos and limits, a full queue, and a
server killed in the middle of a job. Plus the SQLite job queue on its own."""

from __future__ import annotations

import csv
import io
import json
import signal
import threading

import httpx
import numpy as np
import pytest
from helpers import write_mkv, write_mp4
from server_helpers import (
    K5,
    Server,
    frames,
    make_checkpoint,
    png,
    sse_events,
    wait_for,
)

MAX_UPLOAD_MB = 1.0
MAX_DURATION_S = 20.0


@pytest.fixture(scope="module")
def checkpoint(robot_hand, tmp_path_factory):
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "run", robot_hand)


@pytest.fixture(scope="module")
def server(checkpoint, tmp_path_factory):
    s = Server(tmp_path_factory.mktemp("jobs") / "data", checkpoint, job_chunk_frames=8,
               max_upload_mb=MAX_UPLOAD_MB, max_duration_s=MAX_DURATION_S).start()  # fmt: skip
    yield s
    s.stop()


def _upload(client, path, **data):
    with open(path, "rb") as fh:
        return client.post("/v1/videos", files={"file": (path.name, fh, "video/mp4")}, data=data)


def _done(client, job_id) -> dict:
    events = sse_events(client, f"/v1/jobs/{job_id}/events")
    assert events[-1]["event"] in ("done", "failed"), events
    return client.get(f"/v1/jobs/{job_id}").json()


# ----------------------------------------------------------------------------- a whole job
def test_video_job_end_to_end_at_30_hz(client, tmp_path, predictor, robot_hand):
    t = 30
    imgs = frames(t, seed=1)
    video = write_mp4(tmp_path / "clip.mp4", imgs, fps=30, lossless=True)
    r = _upload(client, video, reflex_threshold="0.01", reflex_reset_s="0.2")
    assert r.status_code == 202, r.text
    job = r.json()
    assert r.headers["location"] == f"/v1/jobs/{job['id']}"
    assert job["state"] == "queued" and job["filename"] == "clip.mp4"
    assert job["video"]["frames"] == t and job["video"]["fps"] == pytest.approx(30)
    assert job["reflex"] == {"threshold": 0.01, "reset_s": 0.2}

    # progress as server-sent events, in order, ending with done
    events = sse_events(client, job["links"]["events"])
    kinds = [e["event"] for e in events]
    assert kinds[:2] == ["queued", "running"] and kinds[-1] == "done"
    assert set(kinds[2:-1]) == {"progress"}
    ids = [e["id"] for e in events]
    assert ids == list(range(1, len(ids) + 1))
    progress = [e["data"]["progress"] for e in events if e["event"] == "progress"]
    assert progress == sorted(progress) and len(progress) >= t // 8
    done_frames = [e["data"]["frames_done"] for e in events if e["data"].get("stage") == "predicting"]
    assert done_frames == [8, 16, 24, 30]
    # replay from the middle: Last-Event-ID (what a browser sends on reconnecting) and ?after=
    tail = sse_events(client, job["links"]["events"], headers={"Last-Event-ID": str(ids[-3])})
    assert [e["id"] for e in tail] == ids[-2:]
    assert [e["id"] for e in sse_events(client, job["links"]["events"] + f"?after={ids[-2]}")] == ids[-1:]
    assert sse_events(client, job["links"]["events"] + "?after=99999") == []  # a finished job's stream ends

    info = client.get(f"/v1/jobs/{job['id']}").json()
    assert info["state"] == "done" and info["progress"] == 1 and info["attempts"] == 1
    assert info["result"]["frames"] == t and info["result"]["resampled"] is False

    # JSON result: the library's predictions of the decoded frames
    from mtnet.video import decode_video

    d = client.get(f"/v1/jobs/{job['id']}/result").json()
    meta = d["meta"]
    assert meta["fps"] == 30 and meta["resampled"] is None and meta["frames"] == t
    assert meta["fingers"] == robot_hand.fingers and meta["first_predicted_frame"] == K5 - 1
    decoded = decode_video(video, target_size=lambda w, h: (predictor.width, predictor.height))["frames"]
    expected = predictor.predict_video(decoded)
    mag = np.linalg.norm(expected.forces, axis=-1)
    for i, f in enumerate(robot_hand.fingers):
        curve = d["finger_max"][f]
        assert curve[: K5 - 1] == [None] * (K5 - 1)
        assert np.allclose(curve[K5 - 1 :], mag[:, robot_hand.taxel_finger == i].max(axis=1), atol=1e-5)
    for s in robot_hand.sensor_names:  # no prediction is null in every series, contact too (it was false: "no contact")
        assert d["contact"][s][: K5 - 1] == [None] * (K5 - 1) and all(isinstance(v, bool) for v in d["contact"][s][K5 - 1 :])
    assert len(d["times"]) == t and d["times"][1] == pytest.approx(1 / 30)
    assert d["source_frame"] == list(range(t))
    from mtnet.reflex import motion_curve, simulate_reflex

    assert np.allclose(d["motion"], motion_curve(decoded), atol=1e-4)
    assert "forces" not in d
    # the reflex events of the job's own settings (0.01 N: the untrained model's forces cross it)
    fm = np.array([d["finger_max"][f] for f in robot_hand.fingers], dtype=float).T
    from mtnet.reflex import ReflexConfig

    ref = simulate_reflex(fm, times=d["times"], fingers=robot_hand.fingers, config=ReflexConfig(0.01, 0.2))
    assert [(e["finger_name"], e["frame"]) for e in d["events"]] == [(e.finger_name, e.frame) for e in ref]
    assert d["events"] and meta["reflex"]["threshold"] == 0.01
    with_forces = client.get(f"/v1/jobs/{job['id']}/result", params={"forces": "true"}).json()
    assert np.allclose(np.array(with_forces["forces"][K5 - 1 :], dtype=float), expected.forces, atol=1e-5)

    # NPZ: every array
    z = np.load(io.BytesIO(client.get(f"/v1/jobs/{job['id']}/result", params={"format": "npz"}).content), allow_pickle=False)
    assert z["forces"].shape == (t, 1140, 3) and np.isnan(z["forces"][: K5 - 1]).all()
    assert np.allclose(z["forces"][K5 - 1 :], expected.forces, atol=1e-5)
    assert z["contact"].shape == (t, robot_hand.n_sensors) and z["finger_max"].shape == (t, robot_hand.n_fingers)
    assert json.loads(str(z["meta"]))["job"] == job["id"]

    # CSV: one row per frame
    r = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "csv"})
    assert r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len(rows) == t and rows[0]["index_max_N"] == "" and rows[K5 - 1]["index_max_N"] != ""
    assert float(rows[K5]["thumb_max_N"]) == pytest.approx(d["finger_max"]["thumb"][K5], rel=1e-4)
    assert rows[K5]["index_distal_contact"] in ("0", "1")


def test_job_equals_mtnet_predict_on_the_same_video(client, tmp_path, checkpoint, robot_hand):
    """Chunks encoded by several threads (45 frames, chunks of 8, job_threads 2) give what
    ``mtnet predict`` (one pass over the decoded video) writes for the same file."""
    from mtnet.cli import main as cli

    video = write_mp4(tmp_path / "clip.mp4", frames(45, seed=4), fps=30, lossless=True)
    job = _done(client, _upload(client, video).json()["id"])
    assert job["state"] == "done", job
    z = np.load(io.BytesIO(client.get(f"/v1/jobs/{job['id']}/result", params={"format": "npz"}).content), allow_pickle=False)
    out = tmp_path / "predict.npz"
    from click.testing import CliRunner

    res = CliRunner().invoke(cli, ["predict", str(video), "--checkpoint", str(checkpoint), "--out", str(out)])
    assert res.exit_code == 0, res.output
    ref = np.load(out, allow_pickle=False)
    assert z["forces"].shape == ref["forces"].shape == (45, robot_hand.n_taxels, 3)
    assert np.isnan(z["forces"][: K5 - 1]).all() and np.isnan(ref["forces"][: K5 - 1]).all()
    assert np.abs(z["forces"][K5 - 1 :] - ref["forces"][K5 - 1 :]).max() <= 1e-6
    assert np.abs(z["contact_prob"][K5 - 1 :] - ref["contact_prob"][K5 - 1 :]).max() <= 1e-6
    assert np.array_equal(z["contact"][K5 - 1 :], ref["contact"][K5 - 1 :])
    assert np.allclose(z["times"], ref["timestamps"], atol=1e-9)


def test_csv_with_per_taxel_forces(client, tmp_path, robot_hand):
    video = write_mp4(tmp_path / "clip.mp4", frames(12, seed=5), fps=30)
    job = _done(client, _upload(client, video).json()["id"])
    z = np.load(io.BytesIO(client.get(f"/v1/jobs/{job['id']}/result", params={"format": "npz"}).content), allow_pickle=False)
    plain = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "csv"})
    r = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "csv", "forces": "true"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/csv")
    assert f'{job["id"]}-forces.csv' in r.headers["content-disposition"]
    rows = list(csv.reader(io.StringIO(r.text)))
    header, body = rows[0], rows[1:]
    n = robot_hand.n_taxels
    base = next(csv.reader(io.StringIO(plain.text)))
    assert header[: len(base)] == base  # the per-frame columns first, as without forces
    assert header[len(base) :][:3] == ["taxel0_normal_N", "taxel0_shear_u_N", "taxel0_shear_v_N"]
    assert header[-1] == f"taxel{n - 1}_shear_v_N" and len(header) == len(base) + 3 * n
    assert len(body) == 12 and all(len(row) == len(header) for row in body)
    assert [row[: len(base)] for row in body] == list(csv.reader(io.StringIO(plain.text)))[1:]
    assert body[K5 - 2][len(base) :] == [""] * (3 * n)  # no prediction yet: empty cells
    got = np.array([[float(x) for x in row[len(base) :]] for row in body[K5 - 1 :]]).reshape(-1, n, 3)
    assert np.allclose(got, z["forces"][K5 - 1 :], rtol=1e-5, atol=1e-9)


def test_other_frame_rates_are_resampled_and_said_so(client, tmp_path):
    video = write_mp4(tmp_path / "slow.mp4", frames(15, seed=2), fps=10)
    job = _done(client, _upload(client, video).json()["id"])
    assert job["state"] == "done" and job["result"]["resampled"] is True and job["result"]["source_fps"] == pytest.approx(10)
    d = client.get(f"/v1/jobs/{job['id']}/result").json()
    assert d["meta"]["resampled"] == {"from_fps": 10.0, "to_fps": 30.0, "source_frames": 15, "frames": 43}
    assert len(d["times"]) == 43 and d["source_frame"][:6] == [0, 0, 1, 1, 1, 2]


def test_a_portrait_phone_video_is_predicted_upright(client, tmp_path, predictor):
    """Landscape frames and a display matrix turning them a quarter: the job reports the size a
    player shows and predicts the turned frames, as mtnet predict does."""
    from mtnet.video import decode_video

    video = write_mp4(tmp_path / "phone.mp4", frames(8, h=48, w=64, seed=5), rotation=90)
    job = _done(client, _upload(client, video).json()["id"])
    assert (job["video"]["width"], job["video"]["height"]) == (48, 64)
    got = np.load(io.BytesIO(client.get(f"/v1/jobs/{job['id']}/result", params={"format": "npz"}).content))["forces"]
    decoded = decode_video(video, target_size=lambda w, h: (predictor.width, predictor.height))
    assert decoded["native"] == (48, 64)  # turned before the resize to the model's size
    assert np.allclose(got[K5 - 1 :], predictor.predict_video(decoded["frames"]).forces, atol=1e-4)


def test_a_30_hz_video_with_millisecond_time_stamps_keeps_every_frame(client, tmp_path):
    """Matroska stores 30 Hz time stamps rounded to the millisecond, the 20th frame at
    0.633 s, short of 19/30 s: it was dropped, and the job said it had resampled 30 Hz to 30 Hz."""
    video = write_mkv(tmp_path / "clip.mkv", frames(20, seed=3))
    job = _done(client, _upload(client, video).json()["id"])
    assert job["state"] == "done" and job["result"]["resampled"] is False, job
    d = client.get(f"/v1/jobs/{job['id']}/result").json()
    assert d["meta"]["resampled"] is None and d["meta"]["frames"] == 20 and d["source_frame"] == list(range(20))


def test_an_mpeg_ts_upload_cut_short_is_predicted_with_a_warning(client, tmp_path):
    """A .ts cut off mid-stream is accepted for the frames up to the cut (the
    format declares no length), and the job says the rest was lost."""
    from helpers import write_ts

    data = write_ts(tmp_path / "whole.ts", frames=30).read_bytes()
    cut = tmp_path / "cut.ts"
    cut.write_bytes(data[: int(len(data) * 0.7)])
    job = _done(client, _upload(client, cut).json()["id"])
    assert job["state"] == "done", job
    (warning,) = job["video"]["warnings"]
    assert warning.startswith("the upload: it ends inside an MPEG-TS packet") and "lost" in warning
    assert 0 < job["video"]["frames"] < 30 and str(tmp_path) not in warning
    whole = _done(client, _upload(client, tmp_path / "whole.ts").json()["id"])
    assert whole["state"] == "done" and "warnings" not in whole["video"]


def test_list_and_delete_jobs(client, tmp_path, server):
    video = write_mp4(tmp_path / "a.mp4", frames(8, seed=3))
    a = _done(client, _upload(client, video).json()["id"])
    b = _done(client, _upload(client, video).json()["id"])
    listed = client.get("/v1/jobs").json()
    ids = [j["id"] for j in listed["jobs"]]
    assert ids.index(b["id"]) < ids.index(a["id"])  # newest first
    assert listed["counts"]["done"] >= 2
    assert all(j["state"] == "done" for j in client.get("/v1/jobs", params={"state": "done"}).json()["jobs"])
    assert len(client.get("/v1/jobs", params={"limit": 1}).json()["jobs"]) == 1
    assert client.get("/v1/jobs", params={"state": "bogus"}).status_code == 422
    assert client.delete(f"/v1/jobs/{a['id']}").status_code == 204
    assert not (server.data_dir / "jobs" / a["id"]).exists()
    for path in (f"/v1/jobs/{a['id']}", f"/v1/jobs/{a['id']}/result", f"/v1/jobs/{a['id']}/events"):
        r = client.get(path)
        assert r.status_code == 404 and "no job" in r.json()["detail"]
    assert client.delete(f"/v1/jobs/{a['id']}").status_code == 404
    # the other job and its result are untouched
    assert client.get(f"/v1/jobs/{b['id']}/result").status_code == 200


@pytest.mark.parametrize("path", ["/v1/jobs/nope", "/v1/jobs/nope/events", "/v1/jobs/nope/result"])
def test_unknown_job_id(client, path):
    r = client.get(path)
    assert r.status_code == 404 and "no job 'nope'" in r.json()["detail"]


def test_result_format_must_be_known(client, tmp_path):
    job = _done(client, _upload(client, write_mp4(tmp_path / "a.mp4", frames(6))).json()["id"])
    r = client.get(f"/v1/jobs/{job['id']}/result", params={"format": "xml"})
    assert r.status_code == 422 and "format" in r.json()["detail"]


# ----------------------------------------------------------------------------- bad videos
def _mp4_bytes(tmp_path, t=10, **kw) -> bytes:
    return write_mp4(tmp_path / "good.mp4", frames(t, **kw)).read_bytes()


def _zero_frame_video(tmp_path) -> bytes:
    import av

    p = tmp_path / "zero.mkv"
    c = av.open(str(p), "w", format="matroska")
    s = c.add_stream("libx264", rate=30)
    s.width, s.height, s.pix_fmt = 32, 24, "yuv420p"
    c.start_encoding()  # writes the header: a container with a video stream and no frames
    for pkt in s.encode():
        c.mux(pkt)
    c.close()
    return p.read_bytes()


def _repeated_time_stamps_video(tmp_path) -> bytes:
    """Twelve frames whose 4th and 5th repeat the 3rd's time stamp (a muxer's or an
    editor's fault): the job's 30 Hz resampling cannot order them."""
    return write_mkv(tmp_path / "repeated.mkv", frames(12), [0, 33, 66, 66, 66, 100, 133, 166, 200, 233, 266, 300]).read_bytes()


@pytest.fixture(scope="module")
def earlier_job(client, tmp_path_factory):
    """A finished job made before the bad inputs: it and its result must survive them."""
    video = write_mp4(tmp_path_factory.mktemp("earlier") / "earlier.mp4", frames(8, seed=11))
    job = _done(client, _upload(client, video).json()["id"])
    return job["id"], client.get(f"/v1/jobs/{job['id']}/result", params={"format": "npz"}).content


@pytest.mark.parametrize(
    "make, status, message",
    [
        (lambda tp: b"this is a text file, named like a video", 422, "not a video file"),
        # FFmpeg's reason in words, not its exception's class name (InvalidDataError)
        (lambda tp: np.random.default_rng(0).integers(0, 256, 20000, dtype=np.uint8).tobytes(), 422, "truncated (invalid data found when processing input); export"),
        (lambda tp: b"", 422, "empty"),
        (lambda tp: _mp4_bytes(tp)[: len(_mp4_bytes(tp)) // 2], 422, "truncated"),
        (_zero_frame_video, 422, "zero-frame"),
        (lambda tp: write_mp4(tp / "4k.mp4", np.zeros((2, 2160, 3840, 3), np.uint8)).read_bytes(), 413, "3840x2160"),
        (lambda tp: write_mp4(tp / "long.mp4", frames(50, h=16, w=16), fps=2).read_bytes(), 413, "lasts"),
        (lambda tp: write_mp4(tp / "short.mp4", frames(K5 - 1)).read_bytes(), 422, f"needs at least {K5}"),
        (lambda tp: png(frames(1)[0]), 422, "an image (png_pipe), not a video"),
        (_repeated_time_stamps_video, 422, "frame time stamps must increase (frame 3 at 0.0660 s after 0.0660 s)"),
    ],
    ids=["text", "noise", "empty", "truncated", "zero-frame", "4k", "over-duration", "shorter-than-a-window", "png",
         "repeated-time-stamps"],
)
def test_bad_videos_are_refused_with_a_reason(client, tmp_path, server, earlier_job, make, status, message):
    before = client.get("/v1/jobs").json()["counts"]
    r = client.post("/v1/videos", files={"file": ("clip.mp4", make(tmp_path), "video/mp4")})
    assert r.status_code == status, r.text
    assert message in r.json()["detail"] and "clip.mp4" in r.json()["detail"]
    after = client.get("/v1/jobs").json()["counts"]
    assert after == before  # no job made, nothing lost
    leftovers = [p for p in (server.data_dir / "jobs").iterdir() if not any(p.glob("result.npz"))] if (server.data_dir / "jobs").exists() else []
    states = {p.name: client.get(f"/v1/jobs/{p.name}").status_code for p in leftovers}
    assert all(code == 200 for code in states.values()), states  # no orphaned upload directories
    job_id, result = earlier_job  # the earlier job and its result are untouched
    assert client.get(f"/v1/jobs/{job_id}").json()["state"] == "done"
    assert client.get(f"/v1/jobs/{job_id}/result", params={"format": "npz"}).content == result


def test_bad_upload_requests(client, tmp_path):
    good = _mp4_bytes(tmp_path)
    r = client.post("/v1/videos", content=good, headers={"content-type": "video/mp4"})
    assert r.status_code == 415 and "multipart/form-data" in r.json()["detail"]
    r = client.post("/v1/videos", files={"video": ("a.mp4", good)})
    assert r.status_code == 422 and "field 'file'" in r.json()["detail"]
    r = client.post("/v1/videos", files={"file": ("a.mp4", good)}, data={"reflex_threshold": "high"})
    assert r.status_code == 422 and "reflex_threshold must be a number" in r.json()["detail"]
    r = client.post("/v1/videos", files={"file": ("a.mp4", good)}, data={"reflex_reset_s": "nan"})
    assert r.status_code == 422 and "finite" in r.json()["detail"]
    r = client.post("/v1/videos", content=b"--xyz\r\ngarbage", headers={"content-type": "multipart/form-data; boundary=xyz"})
    assert r.status_code in (400, 422) and r.json()["detail"]
    r = client.post("/v1/videos", files={"file": ("a.mp4", good)}, data={"reflex_treshold": "0.1"})  # misspelt: refused, not ignored
    assert r.status_code == 422 and "unknown field(s) 'reflex_treshold'" in r.json()["detail"] and "reflex_threshold" in r.json()["detail"]


def test_upload_size_limit_from_the_declared_length(client):
    big = b"\0" * int(MAX_UPLOAD_MB * 1024 * 1024 * 1.5)
    r = client.post("/v1/videos", files={"file": ("big.mp4", big)})
    assert r.status_code == 413 and "most this server accepts" in r.json()["detail"] and "max_upload_mb, MTNET_MAX_UPLOAD_MB" in r.json()["detail"]


def _unfinished_upload(port: int, content: bytes, repeat: int = 1) -> bytes:
    """POST /v1/videos by hand: chunked, the file part's first bytes (``content``, ``repeat`` times),
    and then the body never ends. -> the server's reply (it can only come before the end)."""
    import socket

    boundary = "b0undary"
    head = f'--{boundary}\r\nContent-Disposition: form-data; name="file"; filename="big.mp4"\r\nContent-Type: video/mp4\r\n\r\n'

    def chunk(data: bytes) -> bytes:
        return f"{len(data):x}\r\n".encode() + data + b"\r\n"

    with socket.create_connection(("127.0.0.1", port), timeout=60) as sock:
        sock.sendall(
            (f"POST /v1/videos HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: multipart/form-data; boundary={boundary}\r\n"
             "Transfer-Encoding: chunked\r\n\r\n").encode()
        )  # fmt: skip
        sock.sendall(chunk(head.encode()))
        try:
            for _ in range(repeat):
                for i in range(0, len(content), 65536):
                    sock.sendall(chunk(content[i : i + 65536]))
        except OSError:
            pass  # the server answered and closed while we were still sending
        reply = b""
        while b"\r\n\r\n" not in reply or not reply.rstrip().endswith(b"}"):
            data = sock.recv(65536)
            if not data:
                break
            reply += data
    return reply


def test_upload_size_limit_while_streaming(server, client):
    """No Content-Length (chunked), and the body never ends: the server still answers 413 once the
    limit has streamed in, so it judged the upload while reading it, not after."""
    reply = _unfinished_upload(server.port, b"\0" * 65536, repeat=int(MAX_UPLOAD_MB * 16 * 1.5))  # 1.5x the limit
    assert b" 413 " in reply.split(b"\r\n", 1)[0], reply[:500]
    assert b"most this server accepts" in reply
    assert client.get("/v1/health").status_code == 200  # and it keeps serving


@pytest.mark.parametrize("kind", ["4k", "long"])
def test_resolution_and_duration_judged_while_streaming(server, client, tmp_path, kind):
    """A video whose header comes first (here an MP4 written with faststart) is refused from its
    first bytes, while the rest of the upload has not arrived (and never does)."""
    rng = np.random.default_rng(0)
    if kind == "4k":
        video = write_mp4(tmp_path / "4k.mp4", rng.integers(0, 256, (1, 2160, 3840, 3), dtype=np.uint8), faststart=True)
        expect = b"3840x2160"
    else:
        video = write_mp4(tmp_path / "long.mp4", rng.integers(0, 256, (50, 64, 64, 3), dtype=np.uint8), fps=2, faststart=True)
        expect = b"lasts 25.0 s"
    data = video.read_bytes()
    assert len(data) > 200_000
    reply = _unfinished_upload(server.port, data[: len(data) * 2 // 3])  # two thirds, then nothing
    assert b" 413 " in reply.split(b"\r\n", 1)[0], reply[:500]
    assert expect in reply
    assert client.get("/v1/health").status_code == 200


# ----------------------------------------------------------------------------- full queue, restart
@pytest.fixture()
def slow_server(checkpoint, tmp_path):
    """Jobs of 2 frames per step, 1 s pause after each (so that a job is caught running), one waiting job at most."""
    s = Server(tmp_path / "data", checkpoint, job_chunk_frames=2, job_throttle_s=1.0, max_queued_jobs=1, retry_after_s=7).start()
    yield s
    s.kill()


def test_full_queue_then_restart_in_the_middle_of_a_job(slow_server, checkpoint, tmp_path):
    s = slow_server
    video = write_mp4(tmp_path / "clip.mp4", frames(40, seed=9))
    with s.client() as c:
        a = _upload(c, video).json()["id"]
        # the server is open on loopback: no token needed
        assert s.token is None
        # wait until A runs and has made progress (read from its event stream, not from a clock)
        seen = []

        def read_events():
            with c.stream("GET", f"/v1/jobs/{a}/events") as r:
                for line in r.iter_lines():
                    if line.startswith("event: "):
                        seen.append(line[7:])
                        if seen.count("progress") >= 2:
                            return

        reader = threading.Thread(target=read_events, daemon=True)
        reader.start()
        reader.join(120)
        assert seen[:2] == ["queued", "running"] and seen.count("progress") >= 2
        # a second server on the same data directory refuses to start (it would re-queue A under the first)
        with pytest.raises(RuntimeError, match="another server is using the data directory"):
            Server(s.data_dir, checkpoint).start()
        b = _upload(c, video).json()["id"]  # waits: the one queue place
        r = _upload(c, video)
        assert r.status_code == 503 and r.headers["retry-after"] == "7" and "queue is full" in r.json()["detail"]
        assert c.get(f"/v1/jobs/{a}").json()["state"] == "running"
        assert c.get(f"/v1/jobs/{b}").json()["state"] == "queued"
        r = c.get(f"/v1/jobs/{a}/result")
        assert r.status_code == 409 and "not ready" in r.json()["detail"]
    s.kill()  # as in a crash: no shutdown handler runs

    s2 = Server(s.data_dir, checkpoint).start()
    try:
        with s2.client() as c:
            for job_id in (a, b):
                job = _done(c, job_id)
                assert job["state"] == "done", job
                assert c.get(f"/v1/jobs/{job_id}/result").status_code == 200
            ja = c.get(f"/v1/jobs/{a}").json()
            assert ja["attempts"] == 2
            events = sse_events(c, f"/v1/jobs/{a}/events")
            kinds = [e["event"] for e in events]
            assert kinds.index("requeued") > kinds.index("progress")
            requeued = events[kinds.index("requeued")]["data"]
            assert "server stopped while the job ran" in requeued["reason"]
            assert [e["id"] for e in events] == list(range(1, len(events) + 1))
            assert c.get(f"/v1/jobs/{b}").json()["attempts"] == 1
    finally:
        s2.stop()


def test_graceful_stop_requeues_and_delete_stops_a_running_job(slow_server, checkpoint, tmp_path):
    s = slow_server
    video = write_mp4(tmp_path / "clip.mp4", frames(40, seed=10))
    with s.client() as c:
        a = _upload(c, video).json()["id"]
        wait_for(lambda: c.get(f"/v1/jobs/{a}").json()["stage"] == "predicting", "job A predicting")
        assert c.delete(f"/v1/jobs/{a}").status_code == 204  # while it runs
        b = _upload(c, video).json()["id"]  # the worker drops A at its next step and takes B
        wait_for(lambda: c.get(f"/v1/jobs/{b}").json()["stage"] == "predicting", "job B predicting")
        assert c.get(f"/v1/jobs/{a}").status_code == 404 and not (s.data_dir / "jobs" / a).exists()
    # a client follows B's progress while the server stops: uvicorn waits for open
    # connections, so without shutdown_grace_s the stream held the stop until B was done
    followed, opened = [], threading.Event()

    def follow():
        try:
            with s.client() as fc, fc.stream("GET", f"/v1/jobs/{b}/events") as r:
                for line in r.iter_lines():
                    opened.set()
                    if line.startswith("event:"):
                        followed.append(line.partition(":")[2].strip())
        except httpx.HTTPError:  # the server may cut the stream at the end of its grace
            followed.append("cut")
        opened.set()

    follower = threading.Thread(target=follow, daemon=True)
    follower.start()
    assert opened.wait(60)
    s.stop()  # SIGINT: a graceful stop puts the running job back in the queue
    follower.join(60)
    assert not follower.is_alive() and "done" not in followed, followed
    s2 = Server(s.data_dir, checkpoint).start()
    try:
        with s2.client() as c:
            job = _done(c, b)
            assert job["state"] == "done" and job["attempts"] == 2
            kinds = [e["event"] for e in sse_events(c, f"/v1/jobs/{b}/events")]
            assert kinds.count("requeued") == 1 and kinds.count("running") == 2
            reason = next(e for e in sse_events(c, f"/v1/jobs/{b}/events") if e["event"] == "requeued")["data"]["reason"]
            assert "server was stopped" in reason
            assert c.get("/v1/jobs").json()["counts"] == {"queued": 0, "running": 0, "done": 1, "failed": 0}
    finally:
        s2.stop()


def test_a_stop_during_a_step_longer_than_it_waits_is_not_a_crash(checkpoint, tmp_path):
    """SIGTERM (docker stop, systemd) while a job's step outlasts the 10 s the stop waits for its
    worker: the job was left 'running' in the store, and the next start counted that as a crash
    (with job_max_attempts 1 it failed the job)."""
    video = write_mp4(tmp_path / "clip.mp4", frames(40, seed=11))
    s = Server(tmp_path / "data", checkpoint, job_chunk_frames=2, job_throttle_s=30.0)  # each step 30 s
    s.start()
    try:
        with s.client() as c:
            a = _upload(c, video).json()["id"]
            wait_for(lambda: c.get(f"/v1/jobs/{a}").json()["stage"] == "predicting", "job A in its first long step")
        s.proc.send_signal(signal.SIGTERM)
        s.proc.wait(60)  # a graceful stop (uvicorn then exits by the signal it caught, -15), however long the step
    finally:
        s.kill()
    assert "Traceback" not in s.log.read_text(), s.log.read_text()[-3000:]  # nor a worker's error at the stop
    s2 = Server(s.data_dir, checkpoint, job_max_attempts=1).start()  # one crash would fail it
    try:
        with s2.client() as c:
            job = _done(c, a)
            assert job["state"] == "done" and job["attempts"] == 2, job
            requeued = [e["data"] for e in sse_events(c, f"/v1/jobs/{a}/events") if e["event"] == "requeued"]
            assert len(requeued) == 1 and requeued[0]["stopped"] is True and "server was stopped" in requeued[0]["reason"], requeued
    finally:
        s2.stop()


# ----------------------------------------------------------------------------- the queue itself
def test_sqlite_queue_survives_reopening_and_recovers_running_jobs(tmp_path):
    from server.jobs.queue import JobGone, QueueFull
    from server.jobs.sqlite import SQLiteJobQueue

    db = tmp_path / "jobs.sqlite3"
    q = SQLiteJobQueue(db)
    a = q.submit("video", {"n": 1})
    b = q.submit("video", {"n": 2})
    with pytest.raises(QueueFull):
        q.submit("video", {}, limit=2)
    assert q.claim().id == a.id  # oldest first
    q.progress(a.id, 0.5, "predicting", {"frames_done": 4})
    assert q.counts() == {"queued": 1, "running": 1, "done": 0, "failed": 0}
    q.close()  # the process dies with A running

    q = SQLiteJobQueue(db)
    (rec,) = q.recover(max_attempts=2)
    assert rec.id == a.id and rec.state == "queued" and rec.progress == 0
    assert q.claim().id == a.id and q.get(a.id).attempts == 2
    q.close()  # dies again

    q = SQLiteJobQueue(db)
    (rec,) = q.recover(max_attempts=2)
    assert rec.state == "failed" and "2 time(s)" in rec.error and "job_max_attempts" in rec.error
    assert [e.type for e in q.events(a.id)] == ["queued", "running", "progress", "requeued", "running", "failed"]
    assert [e.seq for e in q.events(a.id)] == [1, 2, 3, 4, 5, 6]
    assert [e.seq for e in q.events(a.id, after=4)] == [5, 6]
    # B was never lost
    job = q.claim()
    assert job.id == b.id and job.params == {"n": 2}
    q.complete(b.id, {"frames": 3})
    assert q.get(b.id).state == "done" and q.get(b.id).result == {"frames": 3}
    assert [j.id for j in q.list()] == [b.id, a.id] and [j.id for j in q.list("failed")] == [a.id]
    # a job deleted while it runs: the worker finds out at its next step
    c = q.submit("video", {})
    q.claim()
    assert q.delete(c.id) and not q.delete(c.id)
    with pytest.raises(JobGone):
        q.progress(c.id, 0.1, "predicting")
    # a graceful stop puts a running job back
    d = q.submit("video", {})
    q.claim()
    q.requeue(d.id, "stopping")
    assert q.get(d.id).state == "queued" and q.events(d.id)[-1].data["reason"] == "stopping"
    with pytest.raises(JobGone):  # given back: no longer the worker's to report on
        q.progress(d.id, 0.2, "predicting")
    q.requeue(d.id, "stopping")  # not running: nothing
    assert [e.type for e in q.events(d.id)].count("requeued") == 1
    # graceful stops are not the job's doing: two of them, then one crash, leave it one more start
    q.claim()
    q.requeue(d.id, "stopping")
    q.claim()
    q.close()  # dies with D running: its third start, its first crash
    q = SQLiteJobQueue(db)
    (rec,) = q.recover(max_attempts=2)
    assert rec.id == d.id and rec.state == "queued" and rec.attempts == 3
    q.claim()
    q.close()  # a second crash
    q = SQLiteJobQueue(db)
    (rec,) = q.recover(max_attempts=2)
    assert rec.state == "failed" and "2 time(s)" in rec.error
    q.close()


@pytest.mark.parametrize("rate", [30.0, 10.0, 60.0, 30000 / 1001, 24.0, 7.3, "30, in ms"])
def test_streaming_resampler_picks_what_resample_indices_picks(rate):
    from mtnet.video import resample_indices
    from server.media import Resampler

    times = np.round(np.arange(97) / 30, 3) if rate == "30, in ms" else np.arange(97) / rate
    r = Resampler(30.0)
    got = []
    for i, t in enumerate(times):
        got += [j for j, _ in r.push(t, np.full((1, 1, 3), i, np.uint8))]
    got += [j for j, _ in r.finish()]
    idx = resample_indices(times)
    assert got == (list(range(97)) if idx is None else idx.tolist())

