// The Live page: webcam frames -> WS /v1/stream -> predictions on the 3D hand and the force bars.
"use strict";

const $ = (id) => document.getElementById(id);
const state = { ws: null, stream: null, clip: null, timer: null, inflight: 0, sent: new Map(), fingers: [], predictions: 0,
  latencies: [], rateWindow: [], running: false, viewer: null, session: MT.newSession(), lastEvents: [] };
window.mtnet = state; // the browser tests read this
const LIVE_SCALE_N = 0.25; // the bars' and the 3D colour scale's top (server/viewer/bridge.py)
const MAX_INFLIGHT = 2; // frames waiting for their answer at most: a slow server gets fewer frames, never a queue

function fail(text) {
  MT.show($("error"), text);
}

// #status is a polite live region: written only when its words change, so a screen reader says each phase
// once; the warming-up frame count goes beside it (detail), not read out at every frame.
function setStatus(text, detail = "") {
  if ($("status").textContent !== text) $("status").textContent = text;
  $("status-detail").textContent = detail;
}

// Start and Stop turn each other off: the one that has the keyboard's focus as it turns off hands the
// focus to the other, not to the page's top.
function setButtons(startOn, stopOn) {
  const start = $("start"), stop = $("stop"), focused = document.activeElement;
  start.disabled = !startOn;
  stop.disabled = !stopOn;
  if (focused === start && !startOn && stopOn) stop.focus();
  else if (focused === stop && !stopOn && startOn) start.focus();
}

// A socket this page closes on purpose (Stop, another file, Start again) is marked, so that its close,
// which comes later, is not taken for a lost connection.
function closeSocket() {
  if (!state.ws) return;
  state.ws.intentional = true;
  state.ws.close();
  state.ws = null;
}

function releaseCamera() {
  if (state.stream) state.stream.getTracks().forEach((t) => t.stop());
  state.stream = null;
}

async function start() {
  MT.hide($("error"));
  closeSocket();
  // After a lost connection the camera (or the file) still plays: stream it again. A second camera
  // stream would leave the first one on, its light too, until the tab is closed.
  if (state.clip || (state.stream && state.stream.getVideoTracks().some((t) => t.readyState === "live"))) return connect();
  releaseCamera();
  if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
    return fail(window.isSecureContext
      ? "This browser gives no access to a camera. Try a recent Chrome, Firefox or Safari — or stream a video file instead, with the “or stream a video file” button."
      : "The camera only works on a secure page (https:// or http://localhost). Open the demo over HTTPS, or upload a video on the Predict page.");
  }
  try {
    state.stream = await navigator.mediaDevices.getUserMedia({ video: { width: { ideal: 640 }, height: { ideal: 480 } }, audio: false });
  } catch (e) {
    if (e.name === "NotAllowedError" || e.name === "SecurityError") {
      return fail("Camera permission was refused. Allow the camera for this site (the icon in the address bar) and press Start again — or stream a video file instead, with the “or stream a video file” button.");
    }
    if (e.name === "NotFoundError" || e.name === "OverconstrainedError") {
      return fail("No camera was found. Plug one in and press Start again — or stream a video file instead, with the “or stream a video file” button.");
    }
    return fail(`The camera could not be opened (${e.name}): ${e.message}. Close other programs using it and try again.`);
  }
  $("camera").srcObject = state.stream;
  connect();
}

// Without a camera: a video file played in a loop stands in for it, frames taken as from a camera.
function startClip(file) {
  MT.hide($("error"));
  if (state.running || state.stream || state.clip) stop();
  const v = $("camera");
  state.clip = URL.createObjectURL(file);
  v.srcObject = null;
  v.src = state.clip;
  v.loop = true;
  v.onerror = () => { fail(`This browser cannot play “${file.name}”. Try an MP4 (H.264) or WebM file.`); stop(); };
  v.play().then(connect).catch(() => {}); // a refused play() ends in onerror
}

function connect() {
  const ws = (state.ws = new WebSocket(MT.wsURL(`/v1/stream?viewer=${state.session}`)));
  ws.binaryType = "arraybuffer";
  setStatus("connecting…");
  // a new stream's times start at 0 again: its reflex events are not listed with the last one's
  $("events").tBodies[0].innerHTML = "";
  $("no-events").classList.remove("hidden");
  ws.onopen = () => {
    sendConfig(); // before the first frame: the stream's reflex then uses this page's threshold from the start
    state.running = true;
    state.inflight = 0;
    state.sent.clear();
    frameNo = 0;
    state.t0 = performance.now();
    setButtons(false, true);
    setStatus("streaming");
    schedule();
  };
  ws.onmessage = (ev) => ws === state.ws && onMessage(JSON.parse(ev.data)); // not an older socket's last answers
  ws.onclose = (ev) => {
    if (ws.intentional || ws !== state.ws) return; // closed on purpose, or an older socket: the current stream goes on
    const wasRunning = state.running;
    stopFrames();
    if (ev.code === 1008) return fail("The server refused the stream: its access token is missing or wrong. Open the share link printed by `mtnet demo`.");
    if (wasRunning && (state.stream || state.clip)) {
      fail("The connection to the server was lost. Press Start to try again (is `mtnet demo` still running?).");
    } else if (state.stream || state.clip) {
      fail("The server cannot be reached for the live stream. Is `mtnet demo` still running? Press Start to try again.");
    }
    // the camera (or the clip) still runs, kept for Start to reuse: Stop must still turn it off
    setButtons(true, !!(state.stream || state.clip));
    setStatus("disconnected");
    $("latency").textContent = "–"; // the last stream's figures are not this moment's
    $("rate").textContent = "–";
    resetBars();
  };
}

function onMessage(m) {
  if (m.type === "hello") {
    state.fingers = m.fingers;
    buildBars(m.fingers);
    return;
  }
  if (m.type === "config") {
    // the stream's settings, as the server now holds them
    state.threshold = m.threshold;
    $("threshold-shown").textContent = m.threshold;
    return;
  }
  if (m.type === "error") {
    state.inflight = Math.max(0, state.inflight - 1);
    setStatus("frame refused: " + m.detail);
    return;
  }
  if (m.type !== "prediction") return;
  state.inflight = Math.max(0, state.inflight - 1);
  if (!state.running) return; // an answer after Stop: its stream is over, its events and forces with it
  const sentAt = state.sent.get(m.frame);
  state.sent.delete(m.frame);
  const now = performance.now();
  if (sentAt !== undefined) {
    state.latencies.push(now - sentAt);
    if (state.latencies.length > 30) state.latencies.shift();
    const sorted = [...state.latencies].sort((a, b) => a - b);
    $("latency").textContent = `${Math.round(sorted[sorted.length >> 1])} ms`;
  }
  state.rateWindow.push(now);
  while (state.rateWindow.length && now - state.rateWindow[0] > 2000) state.rateWindow.shift();
  $("rate").textContent = (state.rateWindow.length / 2).toFixed(1);
  if (!m.ready) {
    setStatus("warming up", ` (${m.frame + 1} frames)`);
    return;
  }
  state.predictions += 1;
  setStatus("streaming");
  for (const e of m.events) {
    state.lastEvents.push({ ...e, at: now });
    $("no-events").classList.add("hidden");
    const tr = $("events").tBodies[0].insertRow(0);
    for (const v of [e.time.toFixed(2), e.finger_name, e.force.toFixed(3)]) tr.insertCell().textContent = v;
  }
  state.lastEvents = state.lastEvents.filter((e) => now - e.at < 400);
  for (const f of state.fingers) {
    const v = m.finger_max[f];
    const { fill, value } = state.bars.get(f);
    fill.style.width = `${Math.min(100, (v / LIVE_SCALE_N) * 100)}%`;
    fill.classList.toggle("flick", state.lastEvents.some((e) => e.finger_name === f));
    value.textContent = `${v.toFixed(3)} N`;
    const meter = fill.parentElement;
    meter.setAttribute("aria-valuenow", Math.min(LIVE_SCALE_N, v).toFixed(3));
    meter.setAttribute("aria-valuetext", `${v.toFixed(3)} N`);
  }
}

// The reflex threshold goes to the stream in its config message, when the socket opens and when the field
// changes (server/routes/stream.py); the server's answer is what the bars' sentence then says.
function sendConfig() {
  const field = $("threshold");
  const th = parseFloat(field.value);
  // checked here, so that the server never answers a config with an error (which the page would take for a frame's)
  if (!Number.isFinite(th) || th < 0) return fail("The reflex threshold is a force in newtons, 0 or more (for example 0.1).");
  if ($("error").textContent.startsWith("The reflex threshold")) MT.hide($("error"));
  if (!state.ws || state.ws.readyState !== WebSocket.OPEN) return; // sent when the stream opens
  state.ws.send(JSON.stringify({ type: "config", threshold: th }));
}

// No stream, no force: the bars empty, as the latency and the rate go to "–" (not the last stream's values).
function resetBars() {
  state.lastEvents = [];
  for (const { fill, value } of (state.bars || new Map()).values()) {
    fill.style.width = "0";
    fill.classList.remove("flick");
    value.textContent = "–";
    fill.parentElement.setAttribute("aria-valuenow", "0");
    fill.parentElement.setAttribute("aria-valuetext", "no prediction");
  }
}

// Built from DOM nodes, not HTML text: a finger's name is the hand file's, and one holding a quote or a "<"
// broke the markup and every bar with it. The nodes are kept, looked up by name, not by an id made of it.
function buildBars(fingers) {
  const box = $("bars");
  box.replaceChildren();
  state.bars = new Map();
  fingers.forEach((f, i) => {
    const label = Object.assign(document.createElement("span"), { id: `lbl-${i}`, textContent: f });
    const track = Object.assign(document.createElement("div"), { className: "track" });
    const fill = Object.assign(document.createElement("div"), { className: "fill", id: `bar-${f}` });
    const value = Object.assign(document.createElement("span"), { className: "stat", id: `val-${f}`, textContent: "–" });
    track.setAttribute("role", "meter");
    track.setAttribute("aria-labelledby", label.id);
    track.setAttribute("aria-valuemin", "0");
    track.setAttribute("aria-valuemax", String(LIVE_SCALE_N));
    track.setAttribute("aria-valuenow", "0");
    track.setAttribute("aria-valuetext", "no prediction yet");
    track.appendChild(fill);
    box.append(label, track, value);
    state.bars.set(f, { fill, value });
  });
}

// One frame: the camera image as JPEG with its time (the reflex's reset time is measured on it, and a
// webcam does not run at 30 Hz). Frame numbers count from 0 per stream, as the server's do.
let frameNo = 0;
const canvas = document.createElement("canvas");
function schedule() {
  clearInterval(state.timer);
  state.timer = setInterval(sendFrame, 1000 / parseInt($("fps").value, 10));
}
function sendFrame() {
  const v = $("camera");
  if (!state.running || !state.ws || state.ws.readyState !== WebSocket.OPEN || !v.videoWidth || state.inflight >= MAX_INFLIGHT) return;
  const scale = Math.min(1, 320 / v.videoWidth); // the model reads 160 x 120: no need to send more
  canvas.width = Math.round(v.videoWidth * scale);
  canvas.height = Math.round(v.videoHeight * scale);
  canvas.getContext("2d").drawImage(v, 0, 0, canvas.width, canvas.height);
  state.inflight += 1;
  const n = frameNo++;
  const t = (performance.now() - state.t0) / 1000;
  const image = canvas.toDataURL("image/jpeg", 0.8).split(",")[1];
  state.sent.set(n, performance.now());
  state.ws.send(JSON.stringify({ type: "frame", image, t }));
}

function stopFrames() {
  state.running = false;
  clearInterval(state.timer);
}

function stop() {
  stopFrames();
  closeSocket();
  releaseCamera();
  const v = $("camera");
  v.srcObject = null;
  if (state.clip) {
    v.onerror = null;
    v.removeAttribute("src");
    v.load();
    URL.revokeObjectURL(state.clip);
    state.clip = null;
  }
  $("clip").value = "";
  setButtons(true, false);
  setStatus("camera off");
  resetBars();
  // the last stream's figures are not this one's
  state.latencies = [];
  state.rateWindow = [];
  $("latency").textContent = "–";
  $("rate").textContent = "–";
}

$("start").onclick = start;
$("clip").onchange = () => $("clip").files[0] && startClip($("clip").files[0]);
$("clip-button").onclick = () => $("clip").click(); // a button's click, from Enter or Space too, may open the file chooser
$("stop").onclick = stop;
$("fps").onchange = () => state.running && schedule();
$("threshold").onchange = sendConfig;
state.viewer = new MT.Viewer($("viewer"), $("viewer-banner"), state.session, (m) => {
  if (m.type === "error") MT.show($("viewer-banner"), "3D view: " + m.detail);
});
// what the page says of the shipped model goes when the server runs another (the page works without it)
MT.getJSON("/static/samples/samples.json").then((s) => MT.forModel(s.server || {})).catch(() => {});
