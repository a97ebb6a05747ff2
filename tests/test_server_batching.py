"""Dynamic batching: concurrent /v1/predict requests run together, as the server reports
(each response's ``batch`` and ``GET /v1/metrics``), never judged by timing."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from server_helpers import K5, Server, frames, make_checkpoint, png, wait_for

torch = pytest.importorskip("torch")


@pytest.fixture(scope="module")
def checkpoint(robot_hand, tmp_path_factory):
    return make_checkpoint(tmp_path_factory.mktemp("ckpt") / "run", robot_hand)


def test_concurrent_predictions_are_batched(checkpoint, tmp_path):
    # a long bounded wait, so a batch closes when it is full (4), not when a clock runs out
    s = Server(tmp_path / "data", checkpoint, max_batch=4, max_batch_wait_ms=60_000).start()
    try:
        windows = [frames(K5, seed=i) for i in range(8)]
        out: dict[int, dict] = {}

        def call(i):
            with s.client() as c:
                files = [("frames", (f"{j}.png", png(im), "image/png")) for j, im in enumerate(windows[i])]
                r = c.post("/v1/predict", files=files, data={"include_forces": "false"})
                out[i] = r.json() if r.status_code == 200 else {"error": r.text}

        threads = [threading.Thread(target=call, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(300)
        assert all("batch" in out[i] for i in range(8)), out
        sizes = [out[i]["batch"]["size"] for i in range(8)]
        assert sizes == [4] * 8
        ids = [out[i]["batch"]["id"] for i in range(8)]
        assert sorted(ids.count(b) for b in set(ids)) == [4, 4]  # two batches of four
        with s.client() as c:
            m = c.get("/v1/metrics").json()["predict"]
        assert m["batch_sizes"] == {"4": 2} and m["requests"] == 8 and m["batches"] == 2
        # a window's answer does not depend on the batch it rode in
        from mtnet.predict import Predictor

        p = Predictor(checkpoint)
        h = p.hand
        for i in (0, 5):
            mag = np.linalg.norm(p.predict_window(windows[i]).forces[0], axis=-1)
            for j, f in enumerate(h.fingers):
                assert out[i]["finger_max"][f] == pytest.approx(mag[h.taxel_finger == j].max(), abs=1e-5)
    finally:
        s.stop()


def test_a_full_predict_queue_answers_429_with_retry_after(checkpoint, tmp_path):
    """Over HTTP: one place in the queue, and a pause after each batch (predict_throttle_s) so
    that the place stays taken while the next request arrives; no clock is judged."""
    s = Server(tmp_path / "data", checkpoint, max_batch=1, predict_queue=1, predict_throttle_s=5, retry_after_s=9).start()
    files = [("frames", (f"{j}.png", png(im), "image/png")) for j, im in enumerate(frames(K5))]
    try:
        with s.client() as c:
            assert c.post("/v1/predict", files=files).status_code == 200  # A: answered, then the batcher pauses
            waiting: dict = {}

            def call_b():
                with s.client() as cb:
                    waiting["r"] = cb.post("/v1/predict", files=files)

            b = threading.Thread(target=call_b)
            b.start()  # B: takes the one place and waits there
            wait_for(lambda: c.get("/v1/metrics").json()["predict"]["waiting"] == 1, "B waiting in the queue")
            r = c.post("/v1/predict", files=files)  # C: no place left
            assert r.status_code == 429 and r.headers["retry-after"] == "9"
            assert "1 predictions are waiting" in r.json()["detail"]
            b.join(120)
            assert waiting["r"].status_code == 200  # B is answered once the pause is over: refused, never hung
            assert c.get("/v1/metrics").json()["predict"]["requests"] == 2
    finally:
        s.stop()


def test_batcher_without_batching_and_with_a_full_queue(checkpoint):
    """In process: max_batch=1 runs each request alone; a full queue refuses at once."""
    from mtnet.predict import Predictor, preprocess
    from server.batching import Batcher, Busy

    p = Predictor(checkpoint)
    win = preprocess(frames(K5), p.height, p.width)
    b = Batcher(p, max_batch=1, max_wait_s=10.0, capacity=3)
    futs = [b.submit(win) for _ in range(3)]  # not started yet: the queue fills
    with pytest.raises(Busy, match="3 predictions are waiting"):
        b.submit(win)
    b.start()
    try:
        res = [f.result(120) for f in futs]
    finally:
        b.stop()
    assert [r.batch_size for r in res] == [1, 1, 1] and len({r.batch_id for r in res}) == 3
    assert b.stats()["batch_sizes"] == {"1": 3}
    # a failing batch hands its error to every request in it
    b2 = Batcher(p, max_batch=2, max_wait_s=10.0)
    bad = [b2.submit(torch.zeros(2, 3, p.height, p.width, dtype=torch.uint8)) for _ in range(2)]
    b2.start()
    try:
        for f in bad:
            with pytest.raises(ValueError, match="windows must be"):
                f.result(120)
    finally:
        b2.stop()


def test_overlapping_windows_encode_each_frame_once(checkpoint, tmp_path):
    """A client sliding its window one frame a request: the server's feature cache
    (on by default) encodes each frame once, as GET /v1/metrics counts, and the
    answers are those of the same windows predicted from scratch."""
    t = K5 + 3
    clip = frames(t, seed=11)
    pngs = [png(im) for im in clip]
    s = Server(tmp_path / "data", checkpoint).start()
    try:
        with s.client() as c:
            answers = []
            for i in range(t - K5 + 1):
                files = [("frames", (f"{j}.png", pngs[i + j], "image/png")) for j in range(K5)]
                r = c.post("/v1/predict", files=files, data={"include_forces": "false"})
                assert r.status_code == 200, r.text
                answers.append(r.json())
            cache = c.get("/v1/metrics").json()["predict"]["feature_cache"]
        assert cache == {"capacity": 1024, "frames": t, "hits": (t - K5) * (K5 - 1), "misses": t}
    finally:
        s.stop()
    from mtnet.predict import Predictor

    p = Predictor(checkpoint)
    video = p.predict_video(clip)
    h = p.hand
    for i, a in enumerate(answers):
        mag = np.linalg.norm(video.forces[i], axis=-1)
        for j, f in enumerate(h.fingers):
            assert a["finger_max"][f] == pytest.approx(mag[h.taxel_finger == j].max(), abs=1e-5)
        assert [a["contact_prob"][n] for n in h.sensor_names] == pytest.approx(video.contact_prob[i].tolist(), abs=1e-5)
    # switched off, nothing is kept
    s = Server(tmp_path / "data-off", checkpoint, feature_cache=0).start()
    try:
        with s.client() as c:
            files = [("frames", (f"{j}.png", pngs[j], "image/png")) for j in range(K5)]
            assert c.post("/v1/predict", files=files).status_code == 200
            assert c.get("/v1/metrics").json()["predict"]["feature_cache"] is None
    finally:
        s.stop()
