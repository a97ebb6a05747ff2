"""The demo pages in a real browser: ``mtnet demo`` with the shipped model, Debian's Chromium driven by
Playwright (software WebGL: slow, so few and focused tests). Screenshots go to test-output/screenshots."""

from __future__ import annotations

import json
import re

import httpx
import numpy as np
import pytest
import websockets.sync.client as ws_client
from browser_helpers import CHROMIUM, CHROMIUM_ARGS, Demo, dismiss_webgl_notice, shot
from server_helpers import ROOT

pytestmark = [pytest.mark.browser, pytest.mark.timeout(600)]
THRESHOLD = 0.02  # N: the shipped model under-predicts force; a low reflex threshold makes sure events fire


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    d = Demo(tmp_path_factory.mktemp("demo") / "data").start()
    yield d
    d.stop()


@pytest.fixture(scope="module")
def sample_video(small_dataset, tmp_path_factory):
    """A video the generator makes here: the small dataset's episodes one after the other."""
    from mtnet.data import format as fmt
    from mtnet.data.preview import write_mp4

    manifest = fmt.read_manifest(small_dataset)
    frames = np.concatenate([fmt.read_episode(small_dataset / e["file"]).frames for e in manifest["episodes"]])
    path = tmp_path_factory.mktemp("video") / "generated.mp4"
    write_mp4(path, frames)
    return path


@pytest.fixture(scope="module")
def camera_file(sample_video):
    """The same video as Chromium's fake camera (Y4M, what --use-file-for-fake-video-capture reads; it loops)."""
    import av

    from mtnet.video import decode_video

    frames = decode_video(sample_video)["frames"]
    path = sample_video.with_suffix(".y4m")
    out = av.open(str(path), mode="w", format="yuv4mpegpipe")
    stream = out.add_stream("rawvideo", rate=30)
    stream.width, stream.height, stream.pix_fmt = frames.shape[2], frames.shape[1], "yuv420p"
    for img in frames:
        for packet in stream.encode(av.VideoFrame.from_ndarray(img, format="rgb24")):
            out.mux(packet)
    for packet in stream.encode():
        out.mux(packet)
    out.close()
    return path


@pytest.fixture(scope="module")
def browser(camera_file):
    from pathlib import Path

    if not Path(CHROMIUM).exists():
        pytest.fail(f"{CHROMIUM} is missing: run scripts/bootstrap.sh as root (it installs Debian's chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True,
                              args=[*CHROMIUM_ARGS, f"--use-file-for-fake-video-capture={camera_file}"])  # fmt: skip
        yield b
        b.close()


@pytest.fixture
def open_page(browser):
    """``open_page() -> (page, page errors)``; every page is closed after the test, passed or failed
    (a page left open keeps drawing WebGL in software and slows every later test)."""
    contexts = []

    def make(**kw):
        # tall enough for the 3D view to be on screen: Chromium does not draw an off-screen WebGL iframe
        ctx = browser.new_context(**{"viewport": {"width": 1280, "height": 1200}, **kw})
        ctx.set_default_timeout(90_000)  # software WebGL on shared cores: slow, not stuck
        contexts.append(ctx)
        page = ctx.new_page()
        errors = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        return page, errors

    yield make
    for ctx in contexts:
        ctx.close()


TAXEL_COLOURS = """() => {
  const w = document.getElementById('viewer').contentWindow;
  const node = w.__viserSceneTree && w.__viserSceneTree.getState()['/taxels'];
  if (!node) return null;
  const c = node.message.props.colors;
  let h = 0;
  for (let i = 0; i < c.length; i++) h = (h * 31 + c[i]) % 1000000007;
  return h;
}"""


def test_predict_page_upload_result_and_seek(open_page, demo, sample_video):
    page, errors = open_page()
    page.goto(demo.urls["Predict"])
    # a threshold it cannot take (here "-0.2"; an unreadable one, such as "0.2-", reads as "" and was sent as the
    # server's default, without a word) is refused before the upload
    page.locator("#threshold").press_sequentially("-")
    page.set_input_files("#file", str(sample_video))
    page.wait_for_selector("#error:not(.hidden)")
    assert "The reflex threshold is a force in newtons, 0 or more" in page.inner_text("#error")
    assert page.locator("#upload-box").is_hidden()
    page.fill("#threshold", str(THRESHOLD))
    page.set_input_files("#file", str(sample_video))
    page.wait_for_selector("#results:not(.hidden)", timeout=240_000)
    # the scene holds the hand and its taxels (viser's scene-tree hook, inside the iframe)
    page.wait_for_function("() => window.mtnet.viewer.sceneNodes().includes('/taxels')", timeout=120_000)
    nodes = page.evaluate("() => window.mtnet.viewer.sceneNodes()")
    assert "/hand/palm" in nodes and "/legend" in nodes
    assert sum(n.startswith("/hand/") for n in nodes) >= 10  # palm and every finger segment
    n_points = page.evaluate("() => document.getElementById('viewer').contentWindow.__viserSceneTree.getState()['/taxels'].message.props.points.length")
    assert n_points == 1140 * 3  # x, y, z of every taxel
    # the plot: four finger curves and the motion curve
    labels = page.evaluate("() => window.mtnet.plot.series.map(s => s.label)")
    assert labels[1:] == ["index", "middle", "ring", "thumb", "motion"]
    # the reflex events table fills, as the result says
    result = page.evaluate("() => window.mtnet.result")
    assert result["meta"]["reflex"]["threshold"] == THRESHOLD
    assert len(result["events"]) > 0
    assert page.locator("#events tbody tr").count() == len(result["events"])
    # seeking the video changes the taxel colours: from a frame without prediction to the strongest one
    fm = np.array([[0.0 if v is None else v for v in result["finger_max"][f]] for f in result["meta"]["fingers"]])
    t_peak = float(result["times"][int(np.argmax(fm.max(axis=0)))])
    page.evaluate("() => { const v = document.getElementById('video'); v.pause(); v.currentTime = 0; }")
    page.wait_for_function(f"() => ({TAXEL_COLOURS})() !== null", timeout=60_000)
    page.wait_for_timeout(1500)
    before = page.evaluate(TAXEL_COLOURS)
    page.evaluate(f"() => {{ document.getElementById('video').currentTime = {t_peak}; }}")
    page.wait_for_function(f"() => ({TAXEL_COLOURS})() !== {before}", timeout=60_000)
    # playing: the server runs the scene's clock; the page sends a play message and a resync about
    # once a second, not the time at every frame, and the colours move on with the video
    n0 = page.evaluate("() => window.mtnet.syncs")
    seen = {page.evaluate(TAXEL_COLOURS)}
    page.evaluate("() => { const v = document.getElementById('video'); v.currentTime = 0; v.play(); }")
    page.wait_for_function("() => { const v = document.getElementById('video'); return !v.paused && v.currentTime > 0.2; }")
    t0 = page.evaluate("() => performance.now()")
    for _ in range(6):
        page.wait_for_timeout(500)
        seen.add(page.evaluate(TAXEL_COLOURS))
    page.evaluate("() => document.getElementById('video').pause()")
    playing_s = (page.evaluate("() => performance.now()") - t0) / 1000
    sent = page.evaluate("() => window.mtnet.syncs") - n0
    assert len(seen) >= 3, "the taxel colours follow the playing video"
    assert sent <= 4 + 3 * playing_s, f"{sent} clock messages in {playing_s:.1f} s of playing"  # 30/s before
    # paused again: the scene shows the video's own frame (a seek while paused sets the server's clock)
    page.evaluate("() => { document.getElementById('video').currentTime = 0; }")
    page.wait_for_function(f"() => ({TAXEL_COLOURS})() === {before}", timeout=60_000)
    page.evaluate(f"() => {{ document.getElementById('video').currentTime = {t_peak}; }}")
    page.wait_for_function(f"() => ({TAXEL_COLOURS})() !== {before}", timeout=60_000)
    # a reflex event's time is a button: it seeks from the keyboard too (to just before the event); the row stays
    # a table row, and the button's name begins with the time it shows
    row = page.locator("#events tbody tr").first
    assert row.get_attribute("role") is None and row.get_attribute("tabindex") is None
    seek = row.locator("td").first.locator("button")
    assert seek.get_attribute("aria-label").startswith(seek.inner_text() + " s: seek to ")
    seek.focus()
    page.keyboard.press("Space")
    t_event = max(0.0, result["events"][0]["time"] - 0.3)
    page.wait_for_function(f"() => Math.abs(document.getElementById('video').currentTime - {t_event}) < 0.05")
    # and brings the video and the 3D hand (above the table) on screen, to see the flick
    page.wait_for_function("() => Math.abs(document.querySelector('#results .grid').getBoundingClientRect().top) < 4")
    # event labels on the plot that would overlap are left out (the ticks stay; the table lists them all)
    drawn = page.evaluate("""async () => {
      const r = window.mtnet.result, frame = () => new Promise((done) => requestAnimationFrame(done));
      drawPlot({...r, events: [{time: 1.0, finger_name: 'middle'}, {time: 1.02, finger_name: 'index'}, {time: r.meta.duration_s - 0.5, finger_name: 'ring'}]});
      await frame(); await frame();  // uPlot draws on a later frame
      const n = window.mtnet.labelsDrawn;
      drawPlot(r);
      return n;
    }""")
    assert drawn == 2
    # the force axis has headroom above the peak: the peak and the labels are not on the plot's top edge
    assert page.evaluate("() => window.mtnet.plot.scales.N.max") >= 1.1 * fm.max()
    # the 3D view's banner (a lost connection, the view's own errors) is drawn over the view, not
    # clipped away below it
    where = page.evaluate("""() => {
      const b = document.getElementById('viewer-banner');
      MT.show(b, 'a test of the banner');
      const r = b.getBoundingClientRect(), v = document.querySelector('.viewer').getBoundingClientRect();
      const hit = document.elementFromPoint(r.left + r.width / 2, r.top + r.height / 2);
      const out = {inside: r.height > 0 && r.top >= v.top && r.bottom <= v.bottom, onTop: hit === b};
      MT.hide(b);
      return out;
    }""")
    assert where == {"inside": True, "onTop": True}
    # the link to the result, the downloads and the standalone replay
    job = result["meta"]["job"]
    assert page.get_attribute("#dl-json", "download") == f"{job}.json"
    assert page.get_attribute("#permalink", "href") == f"/?job={job}"
    assert page.url.endswith(f"/?job={job}")
    c = httpx.Client(base_url=demo.base, timeout=120)
    assert c.get(page.get_attribute("#dl-csv", "href")).status_code == 200
    html = c.get(page.get_attribute("#dl-html", "href"))
    assert html.status_code == 200 and html.headers["content-type"].startswith("text/html")
    page.wait_for_timeout(1500)
    dismiss_webgl_notice(page)
    shot(page, "predict-result")
    assert errors == []
    page.close()
    # the standalone replay plays in the browser without the server: its scene holds the hand and the taxels
    replay = sample_video.parent / "replay.html"
    replay.write_bytes(html.content)
    page, errors = open_page()
    page.goto(replay.as_uri())
    page.wait_for_function("() => window.__viserSceneTree && Object.keys(window.__viserSceneTree.getState()).includes('/taxels')", timeout=120_000)
    assert "/hand/palm" in page.evaluate("() => Object.keys(window.__viserSceneTree.getState())")
    page.wait_for_timeout(2000)
    dismiss_webgl_notice(page, frame=None)
    shot(page, "replay-export")


def test_predict_page_refuses_a_file_that_is_not_a_video(open_page, demo, tmp_path):
    page, _ = open_page()
    page.goto(demo.urls["Predict"])
    notes = tmp_path / "notes.txt"
    notes.write_text("not a video")
    page.set_input_files("#file", str(notes))
    page.wait_for_selector("#error:not(.hidden)")
    assert "is not a video" in page.inner_text("#error")
    assert page.is_hidden("#upload-box")
    assert page.evaluate("() => document.getElementById('file').value") == ""  # the same file again is a change again
    # a file that claims to be a video but is not: the server's reason, in words, and the upload box says so too
    fake = tmp_path / "fake.mp4"
    fake.write_bytes(b"\x00" * 5000)
    page.set_input_files("#file", str(fake))
    page.wait_for_function("() => document.getElementById('error').textContent.includes('did not take')", timeout=60_000)
    text = page.inner_text("#error")
    assert "fake.mp4" in text and "Traceback" not in text
    assert page.inner_text("#upload-verb") == "Not accepted:" and page.is_hidden("#upload-progress")
    # a file over the server's upload limit is refused before its bytes are sent
    posts = []
    page.on("request", lambda r: posts.append(r.url) if r.method == "POST" else None)
    huge = tmp_path / "huge.mp4"
    with open(huge, "wb") as fh:  # sparse: 250 MiB on paper, nothing on disk
        fh.truncate(250 * 2**20)
    page.set_input_files("#file", str(huge))
    page.wait_for_function("() => document.getElementById('error').textContent.includes('upload limit')")
    assert "250.0 MiB" in page.inner_text("#error") and "200.0 MiB" in page.inner_text("#error")
    assert page.is_hidden("#upload-box") and posts == []
    page.goto(demo.urls["Predict"].split("?")[0] + "?job=does-not-exist")
    page.wait_for_selector("#error:not(.hidden)")
    assert "cannot be shown" in page.inner_text("#error")
    # a job id is one path segment of the API's URLs, whatever the link says (not a path to /etc)
    asked = []
    page.on("request", lambda r: asked.append(r.url.removeprefix(demo.base)))
    page.goto(demo.urls["Predict"].split("?")[0] + "?job=../../etc")
    page.wait_for_selector("#error:not(.hidden)")
    assert "/v1/jobs/..%2F..%2Fetc" in asked and "/etc" not in asked


def _wait_done(client, job):
    import time

    deadline = time.monotonic() + 300  # a limit for a stuck job, not a timed assertion
    while client.get(f"/v1/jobs/{job}").json()["state"] not in ("done", "failed") and time.monotonic() < deadline:
        time.sleep(0.3)
    assert client.get(f"/v1/jobs/{job}").json()["state"] == "done"


def test_predict_page_follows_a_job_across_reloads_tabs_and_history(open_page, demo, sample_video):
    import re

    # the job's progress stream held back: the address bar must name the job from the upload's 202 on,
    # not only once its result opens
    page, errors = open_page()
    page.route(re.compile(r"/v1/jobs/[^/]+/events"), lambda route: route.abort())
    page.goto(demo.base + "/")
    page.set_input_files("#file", str(sample_video))
    page.wait_for_function("() => new URLSearchParams(location.search).has('job')", timeout=120_000)
    job = page.evaluate("() => new URLSearchParams(location.search).get('job')")
    page.unroute(re.compile(r"/v1/jobs/[^/]+/events"))
    # so a reload (or the same link in another tab) follows the job to its result
    page.reload()
    page.wait_for_selector("#results:not(.hidden)", timeout=240_000)
    assert page.url.endswith(f"/?job={job}")
    c = httpx.Client(base_url=demo.base, timeout=120)
    with open(ROOT / "webui" / "samples" / "robot-touch-a.mp4", "rb") as fh:
        other = c.post("/v1/videos", files={"file": ("robot-touch-a.mp4", fh, "video/mp4")}).json()["id"]
    _wait_done(c, other)

    # another tab that drew Recent jobs while the job was running (the list, as the server then said it)
    tab, tab_errors = open_page()
    tab.on("dialog", lambda dialog: dialog.accept())  # the delete's "are you sure"
    running = {"on": True}

    def jobs_list(route):
        r = route.fetch()
        body = r.json()
        for j in body["jobs"]:
            if j["id"] == job and running["on"]:
                j.update(state="running", progress=0.5)
        route.fulfill(response=r, json=body)

    tab.route(re.compile(r"/v1/jobs\?limit="), jobs_list)
    tab.goto(demo.base + "/")
    row = tab.locator(f'#jobs tr[data-job="{job}"]')
    row.wait_for()
    assert row.locator("td.state").inner_text() == "running 50%"
    assert row.locator("a").inner_text() == "follow"  # a link with a name, not an empty one
    row.locator("td").first.click()  # a running row follows its job (done meanwhile: its result opens)
    tab.wait_for_selector("#results:not(.hidden)", timeout=240_000)
    assert tab.url.endswith(f"/?job={job}")
    # while a job runs the list is asked for again, and no more once none does
    running["on"] = False
    tab.wait_for_function(f"() => document.querySelector('#jobs tr[data-job=\"{job}\"] td.state').textContent === 'done'", timeout=30_000)
    tab.wait_for_function("() => window.mtnet.jobsTimer === null")
    # another result, then Back and Forward go between the two
    tab.locator(f'#jobs tr[data-job="{other}"] td').first.click()
    tab.wait_for_function("() => document.getElementById('result-title').textContent.includes('robot-touch-a.mp4')", timeout=120_000)
    assert tab.url.endswith(f"/?job={other}")
    tab.go_back()
    tab.wait_for_function("() => document.getElementById('result-title').textContent.includes('generated.mp4')", timeout=120_000)
    assert tab.url.endswith(f"/?job={job}")
    tab.go_forward()
    tab.wait_for_function("() => document.getElementById('result-title').textContent.includes('robot-touch-a.mp4')", timeout=120_000)
    # a job can be deleted from its row (after a confirmation); the page says who sees the uploads
    assert "everyone holding its link" in tab.inner_text("#jobs-note")
    tab.locator(f'#jobs tr[data-job="{other}"] button').click()
    tab.wait_for_function(f"() => !document.querySelector('#jobs tr[data-job=\"{other}\"]')")
    assert c.get(f"/v1/jobs/{other}").status_code == 404
    assert tab.is_hidden("#results") and tab.url == demo.base + "/"
    assert tab.evaluate("() => document.activeElement.id") == "jobs"  # the row's button gone, the list has the focus
    assert errors == [] and tab_errors == []


def test_predict_page_samples_one_upload_at_a_time_and_a_server_gone(open_page, demo):
    page, errors = open_page()
    page.goto(demo.base + "/")
    page.wait_for_selector("#samples button")
    # the server gone since the page loaded (here: the sample's request refused by the network)
    page.route("**/static/samples/*.mp4", lambda route: route.abort("connectionrefused"))
    page.locator("#samples button").first.click()
    page.wait_for_selector("#error:not(.hidden)")
    assert "cannot be reached" in page.inner_text("#error")
    assert page.locator("#samples button").first.is_enabled()
    page.unroute("**/static/samples/*.mp4")
    # two presses in quick succession send one video, not two whose progress would mix
    posts = []
    page.on("request", lambda r: posts.append(r.url) if r.method == "POST" and "/v1/videos" in r.url else None)
    page.locator("#samples button").nth(1).focus()
    page.keyboard.press("Enter")
    page.evaluate("() => document.querySelectorAll('#samples button')[2].click()")
    # the button pressed is off while its upload runs, yet keeps the keyboard's focus (a disabled one lost it
    # to the page's top); the result, once open, takes it: its heading
    assert page.evaluate("() => document.activeElement === document.querySelectorAll('#samples button')[1]")
    assert page.locator("#samples button").nth(1).get_attribute("aria-disabled") == "true"
    page.wait_for_selector("#results:not(.hidden)", timeout=240_000)
    assert len(posts) == 1 and "robot-touch-b.mp4" in page.inner_text("#result-title")
    assert page.evaluate("() => document.activeElement.id") == "result-title"
    assert "Processing: done" in page.inner_text("#upload-box")
    # the result deleted from its row: the upload box that told of it goes too, and the focus goes to the list
    # (or, with no job left, to the upload's button), not to the page's top with the row's button
    page.on("dialog", lambda dialog: dialog.accept())
    job = page.evaluate("() => window.mtnet.job.id")
    page.locator(f'#jobs tr[data-job="{job}"] button').press("Enter")
    page.wait_for_function(f"() => !document.querySelector('#jobs tr[data-job=\"{job}\"]')")
    assert page.is_hidden("#results") and page.is_hidden("#upload-box")
    assert page.evaluate("() => document.activeElement.id") in ("jobs", "choose-file")
    assert errors == []


def test_predict_page_says_why_a_jobs_progress_went_back(open_page, demo):
    """A server restarted mid-job: the job is requeued, its progress goes back to 0 (45 % -> 6 %) and its events
    flow again. The page said nothing of the restart, and a "cannot be reached" from a press while the server was
    down stayed up once it was back. Here the job and its event stream are the browser's own (routes)."""
    page, errors = open_page()
    job = "restarted01"
    page.route(f"**/v1/jobs/{job}", lambda route: route.fulfill(json={"id": job, "state": "running", "filename": "clip.mp4",
                                                                      "progress": 0.45, "stage": "predicting"}))  # fmt: skip
    down = {"on": True}

    def events(route):
        if down["on"]:
            return route.abort("connectionrefused")
        route.fulfill(content_type="text/event-stream", body=(
            'id: 7\nevent: requeued\ndata: {"state": "queued", "progress": 0.0, "reason": "the server stopped while the job ran"}\n\n'
            'id: 8\nevent: progress\ndata: {"progress": 0.06, "stage": "predicting", "frames_done": 6, "frames": 100}\n\n'
            "retry: 600000\n\n"))  # fmt: skip

    page.route(f"**/v1/jobs/{job}/events", events)
    page.goto(f"{demo.base}/?job={job}")
    page.wait_for_function("() => document.getElementById('job-stage').textContent.startsWith('connection lost')")
    # a press while the server is down
    page.route("**/static/samples/*.mp4", lambda route: route.abort("connectionrefused"))
    page.locator("#samples button").first.click()
    page.wait_for_function("() => document.getElementById('error').textContent.includes('cannot be reached')")
    down["on"] = False  # the server is back: the stream reconnects by itself
    page.wait_for_function("() => document.getElementById('job-progress').value === 0.06", timeout=60_000)
    assert page.is_hidden("#error")
    assert "the server was restarted: processing starts again from the beginning" in page.inner_text("#upload-box")
    assert errors == []


def test_pages_open_the_file_chooser_from_the_keyboard(open_page, demo):
    """Predict's drop zone was a div acting as a button, whose Space (a keydown, not prevented) scrolled the page;
    Live's "or stream a video file" was a label acting as one. Both are real buttons now: Space and Enter open the
    file chooser, and Space scrolls nothing."""
    page, errors = open_page(viewport={"width": 1280, "height": 500})  # short: a page that can scroll
    # a listener all along keeps Playwright's interception of choosers on (each expect_file_chooser alone turns it
    # on and off again, and a chooser opened in between went amiss)
    page.on("filechooser", lambda chooser: None)
    page.goto(demo.base + "/")
    page.wait_for_selector("#samples button")
    assert page.evaluate("() => document.scrollingElement.scrollHeight > window.innerHeight")
    for key in ("Space", "Enter"):
        page.focus("#choose-file")
        y = page.evaluate("() => window.scrollY")
        with page.expect_file_chooser(timeout=60_000):
            page.keyboard.press(key)
        page.wait_for_timeout(500)  # a scroll would be under way by now
        assert page.evaluate("() => window.scrollY") == y, key
    page.set_viewport_size({"width": 1280, "height": 1200})  # the 3D view on screen, or Chromium does not draw it
    page.goto(demo.base + "/live")
    page.wait_for_function("() => window.mtnet.viewer.sceneNodes().includes('/taxels')", timeout=120_000)
    for key in ("Space", "Enter"):
        page.focus("#clip-button")
        with page.expect_file_chooser(timeout=60_000):  # the first can take seconds, with the 3D view drawn in software
            page.keyboard.press(key)
    assert errors == []


# what a page sends on its stream socket (not the frames), and the camera streams it opened
RECORD_STREAM = """
window.__sent = [];
const send = WebSocket.prototype.send;
WebSocket.prototype.send = function (data) {
  if (this.url.includes('/v1/stream') && typeof data === 'string' && !data.startsWith('{"type":"frame"')) window.__sent.push(JSON.parse(data));
  return send.call(this, data);
};
window.__streams = [];
if (navigator.mediaDevices) {
  const open = navigator.mediaDevices.getUserMedia.bind(navigator.mediaDevices);
  navigator.mediaDevices.getUserMedia = async (c) => { const s = await open(c); window.__streams.push(s); return s; };
}
"""


def test_live_page_threshold_and_switching_what_it_streams(open_page, demo, sample_video):
    page, errors = open_page()
    page.add_init_script(RECORD_STREAM)
    page.goto(demo.urls["Live"])
    # before streaming, the empty sections say what comes there
    assert "appear when streaming starts" in page.inner_text("#bars") and page.is_visible("#no-events")
    page.fill("#threshold", str(THRESHOLD))
    page.focus("#start")
    page.keyboard.press("Enter")
    page.wait_for_function("() => window.mtnet.predictions >= 5", timeout=180_000)
    # Start turned itself off: the keyboard's focus went to Stop, not to the page's top
    assert page.evaluate("() => document.activeElement.id") == "stop"
    # the page's threshold goes to the stream before its first frame, and the reflex fires at it
    assert page.evaluate("() => window.__sent")[0] == {"type": "config", "threshold": THRESHOLD}
    assert page.inner_text("#threshold-shown") == str(THRESHOLD)
    page.wait_for_function("() => document.querySelectorAll('#events tbody tr').length > 0", timeout=120_000)
    assert page.is_hidden("#no-events")
    # its rows do nothing when clicked: no hand cursor on them
    assert page.evaluate("() => getComputedStyle(document.querySelector('#events tbody tr')).cursor") != "pointer"
    # the camera, then a file, then another file: each switch closes the old socket on purpose,
    # which is no lost connection
    for _ in range(2):
        n = page.evaluate("() => window.mtnet.predictions")
        page.set_input_files("#clip", str(sample_video))
        page.wait_for_function(f"() => window.mtnet.predictions >= {n + 5}", timeout=180_000)
        page.wait_for_timeout(1000)
        assert page.is_hidden("#error"), page.inner_text("#error")
    page.wait_for_function("() => document.querySelectorAll('#events tbody tr').length > 0", timeout=120_000)
    # a new threshold goes to the stream at once
    page.fill("#threshold", "0.05")
    page.dispatch_event("#threshold", "change")
    page.wait_for_function("() => document.getElementById('threshold-shown').textContent === '0.05'")
    assert page.evaluate("() => window.__sent")[-1] == {"type": "config", "threshold": 0.05}
    page.click("#stop")
    assert page.inner_text("#latency") == "–" and page.inner_text("#rate") == "–"  # the last stream's figures go
    assert page.evaluate("() => window.__streams.flatMap((s) => s.getTracks()).every((t) => t.readyState === 'ended')")
    # the force bars' too, and Stop hands the focus back to Start
    assert set(page.locator("#bars .stat").all_inner_texts()) == {"–"}
    assert page.evaluate("() => [...document.querySelectorAll('#bars .fill')].every((f) => f.getBoundingClientRect().width === 0)")
    assert page.evaluate("() => document.activeElement.id") == "start"
    # an answer that comes after Stop is not the next stream's: its events are not listed
    rows = page.locator("#events tbody tr").count()
    page.evaluate("""() => onMessage({type: 'prediction', ready: true, frame: 0, events: [{time: 0.1, finger_name: 'index', force: 0.5}],
                                      finger_max: {index: 0.5, middle: 0, ring: 0, thumb: 0}})""")  # fmt: skip
    assert page.locator("#events tbody tr").count() == rows and page.inner_text("#val-index") == "–"
    # a new stream's times start at 0: its events are not listed with the last one's
    assert rows > 0
    page.keyboard.press("Enter")  # Start, which has the focus
    page.wait_for_function("() => document.querySelectorAll('#events tbody tr').length === 0", timeout=60_000)
    page.wait_for_function("() => document.activeElement.id === 'stop'", timeout=60_000)
    page.keyboard.press("Enter")
    assert errors == []


def test_live_page_start_after_a_lost_connection_keeps_one_camera(open_page, demo):
    page, errors = open_page()
    page.add_init_script(RECORD_STREAM)
    page.goto(demo.urls["Live"])
    page.click("#start")
    page.wait_for_function("() => window.mtnet.predictions >= 3", timeout=180_000)
    page.evaluate("() => window.mtnet.ws.close()")  # the connection lost, as when the server restarts
    page.wait_for_selector("#error:not(.hidden)")
    assert "connection to the server was lost" in page.inner_text("#error")
    # the camera still runs, for Start to reuse: Stop can still turn it off, and the last figures go
    assert page.is_enabled("#stop") and page.inner_text("#latency") == "–" and page.inner_text("#rate") == "–"
    n = page.evaluate("() => window.mtnet.predictions")
    page.click("#start")
    page.wait_for_function(f"() => window.mtnet.predictions >= {n + 3}", timeout=180_000)
    page.click("#stop")
    # the camera (and its light) is off after Stop: there was only ever one stream of it
    assert page.evaluate("() => window.__streams.length") == 1
    assert page.evaluate("() => window.__streams.flatMap((s) => s.getTracks()).every((t) => t.readyState === 'ended')")
    assert errors == []


# every text the 3D view's banner shows, in turn (a reason and the retry's words that follow it come a moment apart)
RECORD_BANNER = """
window.__banners = [];
document.addEventListener('DOMContentLoaded', () => {
  const b = document.getElementById('viewer-banner');
  if (!b) return;  // the viser frame, where this script runs too
  new MutationObserver(() => window.__banners.push(b.textContent)).observe(b, {childList: true, characterData: true, subtree: true});
});
"""


def test_the_3d_views_banner_keeps_what_its_control_socket_was_told(open_page, tmp_path):
    """A control socket that the server refuses is sent the reason, then closed; the reconnect
    banner replaced the reason with "the connection was lost", so the page never said why."""
    from server.viewer.bridge import MAX_SESSIONS

    d = Demo(tmp_path / "data").start()  # its own: the sessions made here stay for a minute
    try:
        for i in range(MAX_SESSIONS):  # each control socket makes a session, kept after it closes
            with ws_client.connect(d.base.replace("http", "ws") + f"/viewer/control/full{i:08d}", open_timeout=30):
                pass
        page, errors = open_page()
        page.add_init_script(RECORD_BANNER)
        page.goto(d.urls["Live"])
        page.wait_for_function("() => window.__banners.some((t) => t.includes('Trying again'))")  # the socket closed
        retry = next(t for t in page.evaluate("() => window.__banners") if "Trying again" in t)
        assert retry.startswith(f"3D view: the server already shows {MAX_SESSIONS} 3D views; close a tab and reload. "
                                "Trying again…"), retry  # fmt: skip
        # no seconds that stand still (they did not count down; counting, this live region would say each one)
        assert not re.search(r"\d+ s\b", retry), retry
        assert errors == []
    finally:
        d.stop()


def test_live_page_with_a_fake_camera(open_page, demo):
    # the fake camera plays the generated robot video: the stream predicts touch from it
    page, errors = open_page()
    page.goto(demo.urls["Live"])
    page.wait_for_function("() => window.mtnet.viewer.sceneNodes().includes('/taxels')", timeout=120_000)
    page.click("#start")
    page.wait_for_function("() => window.mtnet.predictions >= 30", timeout=180_000)
    assert page.inner_text("#latency").endswith("ms")
    assert page.inner_text("#val-index").endswith("N")
    page.wait_for_timeout(2000)
    dismiss_webgl_notice(page)
    shot(page, "live")
    page.click("#stop")
    assert page.inner_text("#status") == "camera off"
    assert errors == []


def test_pages_ask_for_nothing_the_server_lacks(open_page, demo):
    """Every request the pages make on load is answered: no 404 in a user's console (the
    browser's own favicon request included, which the pages' icon link answers)."""
    page, errors = open_page()
    missing = []
    page.on("response", lambda r: missing.append(f"{r.status} {r.url}") if r.status >= 400 else None)
    # Chromium's favicon request is not a network event Playwright reports; its 404 shows
    # only as a console error, as it does to a user
    page.on("console", lambda m: missing.append(f"{m.text} ({m.location.get('url')})") if m.type == "error" else None)
    for path in ("/", "/live"):
        page.goto(demo.base + path)
        page.wait_for_load_state("networkidle")
        page.wait_for_timeout(1000)
    icon = page.request.get(demo.base + "/static/favicon.svg")
    assert icon.ok and icon.headers["content-type"].startswith("image/svg+xml")
    assert missing == [] and errors == []


def test_live_page_without_a_camera_says_so(open_page, demo):
    # the permission refused: getUserMedia fails, the page explains what to do
    page, _ = open_page()
    page.add_init_script("navigator.mediaDevices.getUserMedia = () => Promise.reject(new DOMException('denied', 'NotAllowedError'));")
    page.goto(demo.urls["Live"])
    page.click("#start")
    page.wait_for_selector("#error:not(.hidden)")
    assert "permission was refused" in page.inner_text("#error")
    # the button is named, not placed: on a phone it is not beside Start but below it
    assert "with the “or stream a video file” button" in page.inner_text("#error") and "beside" not in page.inner_text("#error")


def test_live_page_streams_a_video_file_in_place_of_a_camera(open_page, demo, sample_video):
    # no camera at all: the page says so and offers a video file, which then streams as a camera would
    page, errors = open_page()
    page.add_init_script("navigator.mediaDevices.getUserMedia = () => Promise.reject(new DOMException('none', 'NotFoundError'));")
    page.goto(demo.urls["Live"])
    page.wait_for_function("() => window.mtnet.viewer.sceneNodes().includes('/taxels')", timeout=120_000)
    page.click("#start")
    page.wait_for_selector("#error:not(.hidden)")
    assert "No camera was found" in page.inner_text("#error") and "stream a video file" in page.inner_text("#error")
    page.set_input_files("#clip", str(sample_video))
    page.wait_for_function("() => window.mtnet.predictions >= 10", timeout=180_000)
    assert page.is_hidden("#error") and page.inner_text("#val-index").endswith("N")
    assert page.get_attribute("#bars .track", "role") == "meter"
    page.click("#stop")
    assert page.inner_text("#status") == "camera off"
    assert page.evaluate("() => window.mtnet.clip") is None
    assert errors == []


def test_remote_demo_needs_its_token(open_page, tmp_path):
    d = Demo(tmp_path / "data", host="0.0.0.0").start()
    try:
        assert d.token and "Share (carries the token)" in d.urls
        assert d.token == (tmp_path / "data" / "demo-token").read_text().strip()
        # without the token: refused, in words for a person and as JSON for a program
        page, _ = open_page()
        r = page.goto(d.base + "/")
        assert r.status == 401 and "needs its access token" in page.inner_text("body")
        assert httpx.get(d.base + "/v1/jobs").status_code == 401
        with pytest.raises(Exception), ws_client.connect(d.base.replace("http", "ws") + "/viewer/control/abcdefgh12") as w:  # noqa: B017 - closed with 1008 after the error message
            assert json.loads(w.recv())["status"] == 401
            w.recv()
        # with the printed link: the page, its sub-requests and its 3D view (cookie) work
        page.goto(d.urls["Predict"])
        page.wait_for_selector("#samples button")
        assert page.locator("#samples button").count() == 3
        # the token leaves the address bar (history, bookmarks, copied links) once the page is loaded
        assert "token" not in page.url and page.url.startswith(d.base)
        # a result's link says it needs the share link too
        assert page.evaluate("() => !document.getElementById('permalink-note').classList.contains('hidden')")
        # a link to the demo followed from another site (a chat) opens it: the cookie is SameSite=Lax;
        # a socket that other site's page opens is refused all the same
        chat = "http://chat.example/"
        page.route(chat, lambda route: route.fulfill(content_type="text/html", body=f'<a id="go" href="{d.base}/?job=nope">result</a>'))
        page.goto(chat)
        opened = page.evaluate(f"""() => new Promise((done) => {{
          const ws = new WebSocket("{d.base.replace('http', 'ws')}/v1/stream");
          ws.onmessage = (ev) => {{ done(JSON.parse(ev.data)); ws.close(); }};
          ws.onclose = () => done(null);
        }})""")
        assert opened is None or (opened["type"] == "error" and opened["status"] in (401, 403)), opened
        with page.expect_navigation():
            page.click("#go")
        assert "needs its access token" not in page.inner_text("body")
        page.wait_for_selector("#error:not(.hidden)")  # the page itself, saying there is no job "nope"
        assert "cannot be shown" in page.inner_text("#error")
        page.goto(d.base + "/live")  # no token in the URL: the cookie carries it, to the viser iframe too
        page.wait_for_function("() => window.mtnet.viewer.sceneNodes().includes('/taxels')", timeout=120_000)
    finally:
        d.stop()


# ----------------------------------------------------------------------------- a phone
PHONE = {"viewport": {"width": 390, "height": 844}, "device_scale_factor": 2, "is_mobile": True, "has_touch": True}
LAYOUT = """(ids) => {
  const out = {scrollWidth: document.scrollingElement.scrollWidth, innerWidth: window.innerWidth, boxes: {}};
  for (const sel of ids) {
    const e = document.querySelector(sel);
    if (!e) { out.boxes[sel] = null; continue; }
    const b = e.getBoundingClientRect();
    out.boxes[sel] = {left: b.left, right: b.right, width: b.width, height: b.height};
  }
  return out;
}"""


def _check_phone_layout(page, boxes: dict[str, tuple[int, int]], controls: list[str]) -> None:
    """No sideways scrolling; each element in ``boxes`` inside the screen's width and at least (w, h) px;
    every control can be tapped (Playwright's actionability checks: visible, stable, not covered); viser's
    own control sheet, which a narrow frame lays over the hand, is hidden."""
    page.wait_for_function("() => !!document.getElementById('viewer').contentWindow.document.querySelector('[data-mt-hidden]')")
    lay = page.evaluate(LAYOUT, list(boxes))
    assert lay["scrollWidth"] <= lay["innerWidth"] + 1, f"the page scrolls sideways: {lay['scrollWidth']} > {lay['innerWidth']}"
    for sel, (w, h) in boxes.items():
        b = lay["boxes"][sel]
        assert b is not None, sel
        assert b["left"] >= -1 and b["right"] <= lay["innerWidth"] + 1, (sel, b)
        assert b["width"] >= w and b["height"] >= h, (sel, b)
    for sel in controls:
        page.locator(sel).scroll_into_view_if_needed()
        page.locator(sel).tap(trial=True, timeout=30_000)


def test_predict_page_on_a_phone(open_page, demo, sample_video):
    # a finished result, opened by its link, on a phone-sized touch screen
    c = httpx.Client(base_url=demo.base, timeout=120)
    # a name without spaces, as cameras and scripts write them: it widened the page past the screen
    name = "robot_touch_recording_2026_12_24_session_03_take_07_left_hand_final_v3.mp4"
    with open(sample_video, "rb") as fh:
        r = c.post("/v1/videos", files={"file": (name, fh, "video/mp4")}, data={"reflex_threshold": str(THRESHOLD)})
    assert r.status_code == 202, r.text
    job = r.json()["id"]
    page, errors = open_page(**PHONE)
    page.goto(f"{demo.base}/?job={job}")
    page.wait_for_selector("#results:not(.hidden)", timeout=240_000)
    page.wait_for_function("() => window.mtnet.viewer.sceneNodes().includes('/taxels')", timeout=120_000)
    page.wait_for_function("() => window.mtnet.plot !== null")
    assert name in page.inner_text("#result-title")
    # a failed job's reason in Recent jobs (its row drawn as listJobs draws one): it stretched the table to 543 px
    page.evaluate("""(job) => { const cell = [...document.querySelectorAll('#jobs tr')].find((tr) => tr.dataset.job === job)
        .querySelector('td.state'); cell.textContent = 'failed: the server stopped while the job ran, 2 time(s) '
        + '(job_max_attempts); its video may be what stops it: try a shorter clip'; }""", job)  # fmt: skip
    _check_phone_layout(page, {"#video": (300, 120), ".viewer": (300, 280), "#plot canvas": (300, 150), "#events": (300, 40),
                               "#seek": (120, 10), "#jobs": (300, 40), "#result-title": (300, 10)},
                        ["#play", "#seek", "#arrows", "#dl-json", "#dl-html", "#permalink", "#drop", "#threshold"])  # fmt: skip
    assert page.locator("#events tbody tr").count() > 0
    page.locator("#results").scroll_into_view_if_needed()
    page.wait_for_timeout(1500)
    dismiss_webgl_notice(page)
    shot(page, "phone-predict")
    # deleted elsewhere (another tab, the API): the page says so, and no longer shows the dead result
    assert c.delete(f"/v1/jobs/{job}").status_code == 204
    page.wait_for_function("() => document.getElementById('error').textContent.includes('was deleted')", timeout=30_000)
    assert page.locator("#results").is_hidden() and name in page.inner_text("#error")
    assert errors == []


def test_live_page_on_a_phone(open_page, demo):
    page, errors = open_page(**PHONE)
    page.goto(demo.urls["Live"])
    page.wait_for_function("() => window.mtnet.viewer.sceneNodes().includes('/taxels')", timeout=120_000)
    _check_phone_layout(page, {"#camera": (300, 0), ".viewer": (300, 280), "#events": (300, 20)},
                        ["#start", "#fps"])  # fmt: skip
    page.tap("#start")
    page.wait_for_function("() => window.mtnet.predictions >= 5", timeout=180_000)
    _check_phone_layout(page, {"#camera": (300, 150), ".viewer": (300, 280), "#bars": (300, 60)}, ["#stop", "#fps"])
    page.wait_for_timeout(1500)
    dismiss_webgl_notice(page)
    shot(page, "phone-live")
    page.tap("#stop")
    assert errors == []


def test_a_model_of_another_hand_with_awkward_finger_names(open_page, robot_hand, sample_video, tmp_path):
    """A hand file's finger names went into the Live page's HTML as text: a quote or a "<" in one broke every
    force bar (a TypeError at each frame); and the Predict page offered the built-in hand's sample clips to a
    model of another hand, with hints about the shipped model's forces."""
    import json as _json

    from mtnet.hand.description import HandDescription
    from server_helpers import make_checkpoint

    d = robot_hand.to_dict()
    text = _json.dumps(d).replace('"index"', '"pointer \\"A\\" <1>"').replace('"index_', '"pointer_')
    hand = HandDescription.from_dict(_json.loads(text))
    assert hand.fingers[0] == 'pointer "A" <1>'
    demo = Demo(tmp_path / "data", checkpoint=make_checkpoint(tmp_path / "run", hand)).start()
    try:
        page, errors = open_page()
        page.goto(demo.urls["Predict"])
        page.wait_for_function("() => document.getElementById('samples').textContent.includes('film the built-in hand')")
        assert f'this server\'s model is for hand “{hand.name}”' in page.inner_text("#samples")
        assert page.locator("#samples button").count() == 0
        assert all(not el.is_visible() for el in page.locator(".shipped-only").all())
        page.goto(demo.urls["Live"])
        page.wait_for_function("() => [...document.querySelectorAll('.shipped-only')].every((e) => e.offsetParent === null)")
        page.set_input_files("#clip", str(sample_video))
        page.wait_for_function("() => window.mtnet.predictions >= 3", timeout=180_000)
        labels = page.locator("#bars > span:not(.stat)").all_inner_texts()
        assert labels == hand.fingers and all(v.endswith(" N") for v in page.locator("#bars .stat").all_inner_texts())
        assert not errors, errors
    finally:
        demo.stop()
