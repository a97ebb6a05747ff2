// The Predict page: upload (or a sample) -> job progress -> the result, in sync with the video.
"use strict";

const $ = (id) => document.getElementById(id);
const VIDEO_EXT = /\.(mp4|m4v|mov|webm|mkv|avi|mpe?g|ogv|wmv|flv|3gp|ts)$/i;
const FINGER_COLOURS = ["#1f77b4", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2"];
const FPS = 30;

const RESYNC_MS = 1000; // while playing, the server's clock for this tab is set again this often
const state = { job: null, result: null, plot: null, viewer: null, useClock: false, clockT: 0, clockPlaying: false,
  sync: null, syncs: 0, duration: 0, events: null, es: null, following: null, boxJob: null, uploading: false, server: {}, jobsTimer: null };
window.mtnet = state; // the browser tests read this

function fail(text) {
  MT.show($("error"), text);
}
function clearError() {
  MT.hide($("error"));
}
const enc = encodeURIComponent; // a job id goes into URLs as it is only if it is one (?job= comes from anywhere)
const JOBS_REFRESH_MS = 2500; // Recent jobs is drawn again this often while one of its jobs is queued or running
const GONE_CHECK_MS = 5000; // how often a shown result asks whether its job still exists (another tab may delete it)

// The address bar names the job this page shows or follows (?job=ID), so that a reload, a second tab or
// a copied link finds it. Opening another job is a new history entry: Back goes to the one before.
function setJobURL(jobId) {
  const url = `/?job=${enc(jobId)}`;
  if (new URLSearchParams(location.search).get("job") === jobId) history.replaceState({ job: jobId }, "", url);
  else history.pushState({ job: jobId }, "", url);
}

// ------------------------------------------------------------------ choosing
function setupChoose() {
  const drop = $("drop"), input = $("file");
  // a real button is the keyboard's way in: Enter and Space click it, and a click may open a file chooser
  // (a keydown need not); a click anywhere else on the zone does the same for a mouse
  $("choose-file").onclick = (e) => { e.stopPropagation(); if (!state.uploading) input.click(); };
  drop.onclick = () => state.uploading || input.click();
  input.onchange = () => {
    const f = input.files[0];
    input.value = ""; // choosing the same file again (another threshold) is then a change too
    if (f) choose(f, f.name);
  };
  drop.ondragover = (e) => { e.preventDefault(); drop.classList.add("over"); };
  drop.ondragleave = () => drop.classList.remove("over");
  drop.ondrop = (e) => {
    e.preventDefault();
    drop.classList.remove("over");
    const f = e.dataTransfer.files[0];
    if (f) choose(f, f.name);
  };
  // the list of samples comes with what the page must know of this server: its upload limit, its token
  MT.getJSON("/static/samples/samples.json").then((s) => {
    state.server = s.server || {};
    $("permalink-note").classList.toggle("hidden", !state.server.token);
    MT.forModel(state.server);
    if (state.server.samples_fit_model === false) {
      // the clips film the built-in hand: a model of another hand would be shown them without a word
      $("samples").textContent = `The bundled samples film the built-in hand; this server's model is for hand ` +
        `“${state.server.model_hand}”: upload a video of that hand.`;
      return;
    }
    for (const clip of s.clips) {
      const b = document.createElement("button");
      b.className = "secondary";
      b.textContent = `${clip.title} (${clip.duration_s} s)`;
      b.onclick = async () => {
        clearError();
        if (state.uploading) return;
        setUploading(true); // from the press on: a second press cannot start a second upload
        let blob = null;
        try {
          const resp = await fetch("/static/samples/" + clip.file);
          if (resp.ok) blob = await resp.blob();
          else fail(resp.status === 401 ? await MT.apiError(resp) : "The sample clip is missing from the server's files.");
        } catch (e) {
          fail(MT.UNREACHABLE); // the server stopped (or the network went) since the page loaded
        } finally {
          setUploading(false);
        }
        if (blob) choose(blob, clip.file);
      };
      $("samples").appendChild(b);
    }
  }).catch((e) => fail(e.message));
}

// One upload at a time: while one is on its way the choose controls are off, so two quick presses
// cannot send two videos whose progress would then mix on one line.
function setUploading(on) {
  state.uploading = on;
  // aria-disabled, not disabled: the button just pressed keeps the keyboard's focus (a disabled one drops
  // it to the page's top); their presses are ignored while state.uploading
  for (const b of [...$("samples").querySelectorAll("button"), $("choose-file")]) b.setAttribute("aria-disabled", on ? "true" : "false");
  $("drop").classList.toggle("busy", on);
}

function mib(n) {
  return `${(n / 2 ** 20).toFixed(1)} MiB`;
}

function choose(file, name) {
  clearError();
  if (state.uploading) return;
  const th = $("threshold");
  if (th.validity.badInput || (th.value !== "" && !(Number(th.value) >= 0))) {
    // an unreadable number field reads as "", which would send the server's default without a word
    $("upload-box").classList.add("hidden");
    return fail("The reflex threshold is a force in newtons, 0 or more (for example 0.1); correct it and choose the video again.");
  }
  const looksLikeVideo = (file.type && file.type.startsWith("video/")) || VIDEO_EXT.test(name || "");
  if (!looksLikeVideo) {
    $("upload-box").classList.add("hidden"); // not the previous file's "Uploaded" above this file's refusal
    return fail(`“${name}” is not a video (${file.type || "unknown type"}). Choose a video file: MP4, WebM, MOV, MKV or AVI.`);
  }
  const limit = state.server.max_upload_bytes;
  if (limit && file.size > limit) {
    // the server would refuse it too, but only once every byte had been sent
    $("upload-box").classList.add("hidden");
    return fail(`“${name}” is ${mib(file.size)}, over this server's upload limit of ${mib(limit)} `
      + "(its setting max_upload_mb, MTNET_MAX_UPLOAD_MB, raises it). Choose a shorter or smaller video.");
  }
  upload(file, name);
}

function upload(file, name) {
  setUploading(true);
  state.boxJob = null; // the upload box now tells of this upload, and of its job once it has one
  $("upload-box").classList.remove("hidden");
  $("upload-name").textContent = name;
  $("upload-verb").textContent = "Uploading";
  $("upload-note").textContent = "";
  $("upload-progress").value = 0;
  $("upload-progress").classList.remove("hidden");
  $("job-line").classList.add("hidden");
  $("job-progress").classList.add("hidden");
  const form = new FormData();
  form.append("file", file, name);
  const th = $("threshold").value;
  if (th !== "") form.append("reflex_threshold", th);
  const xhr = new XMLHttpRequest();
  xhr.open("POST", "/v1/videos");
  xhr.upload.onprogress = (e) => { if (e.lengthComputable) $("upload-progress").value = e.loaded / e.total; };
  // every byte is there: the server now decodes the video to check it (seconds for a long one)
  xhr.upload.onload = () => { $("upload-progress").value = 1; $("upload-note").textContent = " (sent; checking the video…)"; };
  xhr.onerror = () => {
    setUploading(false);
    notAccepted();
    fail("The upload failed: the server cannot be reached. Is `mtnet demo` still running? Try again.");
  };
  xhr.onload = async () => {
    setUploading(false);
    if (xhr.status !== 202) {
      notAccepted();
      const resp = new Response(xhr.responseText, { status: xhr.status, statusText: xhr.statusText });
      // the server's reasons usually begin with the file name: say it once
      let why = await MT.apiError(resp);
      if (why.startsWith(name + ": ")) why = why.slice(name.length + 2);
      return fail(`The server did not take “${name}”: ${why}`);
    }
    $("upload-verb").textContent = "Uploaded";
    $("upload-note").textContent = "";
    const jobId = JSON.parse(xhr.responseText).id;
    setJobURL(jobId); // from now on a reload, or this link in another tab, follows the job too
    follow(jobId);
  };
  xhr.send(form);
}

function notAccepted() {
  $("upload-verb").textContent = "Not accepted:";
  $("upload-note").textContent = "";
  $("upload-progress").value = 0;
  $("upload-progress").classList.add("hidden");
}

// ------------------------------------------------------------------ progress
function stopFollowing() {
  if (state.es) state.es.close();
  state.es = null;
  state.following = null;
  $("job-line").classList.add("hidden");
  $("job-progress").classList.add("hidden");
}

// The stage is in a live region: written only when its words change, so a screen reader says each stage once.
function setStage(text) {
  if ($("job-stage").textContent !== text) $("job-stage").textContent = text;
}

function follow(jobId) {
  stopFollowing(); // one job's progress at a time on the progress line
  state.following = jobId;
  state.boxJob = jobId; // the job the upload box tells of: it goes when that job's result is closed or deleted
  $("upload-box").classList.remove("hidden");
  setStage("queued");
  $("job-frames").textContent = "";
  $("job-progress").value = 0;
  $("job-line").classList.remove("hidden");
  $("job-progress").classList.remove("hidden");
  const es = (state.es = new EventSource(`/v1/jobs/${enc(jobId)}/events`));
  let finished = false;
  const update = (ev) => {
    const d = JSON.parse(ev.data);
    // events flow again: the server is back, and an earlier "cannot be reached" no longer holds
    if ($("error").textContent === MT.UNREACHABLE) clearError();
    if (d.progress !== undefined) $("job-progress").value = d.progress;
    setStage(d.stage || d.state || ev.type);
    $("job-frames").textContent = d.frames_done !== undefined ? ` (${d.frames_done} of ${d.frames} frames)` : "";
    // the progress goes back to 0: say why, not only show the bar jump back
    if (ev.type === "requeued") $("upload-note").textContent = " (the server was restarted: processing starts again from the beginning)";
    // the job's row in Recent jobs says the same, not the state it had when the list was drawn
    const cell = [...document.querySelectorAll("#jobs tr")].find((tr) => tr.dataset.job === jobId)?.querySelector("td.state");
    if (cell && d.progress !== undefined && ev.type !== "done") cell.textContent = `running ${Math.round(d.progress * 100)}%`;
  };
  for (const t of ["queued", "running", "progress", "requeued"]) es.addEventListener(t, update);
  es.addEventListener("done", (ev) => {
    finished = true;
    update(ev);
    es.close();
    state.es = state.following = null;
    openJob(jobId);
  });
  es.addEventListener("failed", (ev) => {
    finished = true;
    es.close();
    setStage("failed");
    $("job-frames").textContent = "";
    $("job-progress").classList.add("hidden");
    fail("Processing failed: " + (JSON.parse(ev.data).error || "no reason given") + ". Try another video.");
    listJobs();
  });
  es.addEventListener("deleted", () => {
    finished = true;
    es.close();
    setStage("deleted");
    $("job-frames").textContent = "";
    $("job-progress").classList.add("hidden");
    fail("The job was deleted before it finished.");
    listJobs();
  });
  es.onerror = () => {
    if (finished) return;
    // EventSource reconnects by itself (resuming after the last event); say so meanwhile
    setStage("connection lost, reconnecting…");
    $("job-frames").textContent = "";
  };
  listJobs();
}

// ------------------------------------------------------------------ results
// Show a job: its result when it is done, its progress while it is queued or running. From Back or
// Forward (fromHistory) the address bar already says which job.
async function openJob(jobId, fromHistory = false) {
  clearError();
  if (state.following && state.following !== jobId) stopFollowing();
  let job;
  try {
    job = await MT.getJSON(`/v1/jobs/${enc(jobId)}`);
  } catch (e) {
    return fail(`That result cannot be shown: ${e.message}`);
  }
  if (job.state === "failed") return fail(`That job failed: ${job.error}. Try another video.`);
  if (!fromHistory) setJobURL(jobId);
  if (job.state !== "done") {
    if (state.following !== jobId) {
      $("upload-name").textContent = job.filename || jobId;
      $("upload-verb").textContent = "Following";
      $("upload-note").textContent = "";
      $("upload-progress").classList.add("hidden");
      follow(jobId);
    }
    return;
  }
  let result;
  try {
    result = await MT.getJSON(`/v1/jobs/${enc(jobId)}/result?format=json`);
  } catch (e) {
    return fail(`The result cannot be read: ${e.message}`);
  }
  state.job = job;
  state.shownName = job.filename || jobId;
  state.result = result;
  state.duration = result.meta.duration_s;
  $("results").classList.remove("hidden");
  $("result-title").textContent = `Result: ${job.filename || jobId} (${result.meta.frames} frames, ${result.meta.duration_s.toFixed(1)} s)`;
  // the result takes the place of what was pressed for it (a sample, the chooser, a row of Recent jobs, which
  // is drawn anew): the keyboard's focus goes to its heading, not to the page's top; not away from a field being typed in
  if (!document.activeElement || !document.activeElement.matches("input, select, textarea")) $("result-title").focus({ preventScroll: true });
  setupVideo(jobId);
  if (!state.viewer) {
    state.viewer = new MT.Viewer($("viewer"), $("viewer-banner"), MT.newSession(), (m) => {
      if (m.type === "job") {
        $("scale-max").textContent = `${m.scale_max} N`;
        state.sync = null; // a job loaded (or loaded again after a reconnect) starts paused at 0: send the clock
      }
      if (m.type === "error") MT.show($("viewer-banner"), "3D view: " + m.detail);
    });
  }
  state.viewer.send({ type: "job", job: jobId });
  state.viewer.send({ type: "arrows", mode: $("arrows").value });
  state.sync = null;
  drawPlot(result);
  fillEvents(result.events);
  for (const f of ["json", "npz", "csv"]) {
    $(`dl-${f}`).href = `/v1/jobs/${enc(jobId)}/result?format=${f}`;
    $(`dl-${f}`).download = `${jobId}.${f}`; // as the server names the NPZ and CSV; its JSON comes without a name
  }
  $("dl-html").href = `/v1/jobs/${enc(jobId)}/replay.html`;
  $("permalink").href = `/?job=${enc(jobId)}`;
  $("seek").max = state.duration;
  listJobs();
  watchForDeletion(jobId);
  $("results").scrollIntoView({ behavior: "smooth" });
}

// A result on screen whose job is deleted elsewhere (another tab, the API) would go on playing in the
// player's buffer while its 3D view, downloads and links are gone: ask now and then, and say so.
function watchForDeletion(jobId) {
  clearTimeout(state.goneTimer);
  state.goneTimer = setTimeout(async () => {
    if (!state.job || state.job.id !== jobId) return; // another result, or none, is shown now
    let resp = null;
    if (!document.hidden) {
      try {
        resp = await fetch(`/v1/jobs/${enc(jobId)}`, { credentials: "same-origin" });
      } catch (e) {
        resp = null; // the server unreachable: not a deletion; asked again later
      }
    }
    if (resp && resp.status === 404 && state.job && state.job.id === jobId) {
      closeResult();
      if (new URLSearchParams(location.search).get("job") === jobId) history.replaceState(null, "", "/");
      fail(`“${state.shownName || jobId}” was deleted (in another tab, or through the API): its result, video and downloads are gone.`);
      listJobs();
      return;
    }
    watchForDeletion(jobId);
  }, GONE_CHECK_MS);
}

function setupVideo(jobId) {
  const v = $("video");
  state.useClock = false;
  MT.hide($("video-error"));
  v.classList.remove("hidden");
  v.onerror = () => {
    // a container or codec this browser does not play: the 3D view and curves still follow the slider,
    // and the player, whose own controls would do nothing, goes
    state.useClock = true;
    v.classList.add("hidden");
    MT.show($("video-error"), "This browser cannot play this video's format; the 3D view and the curves follow the Play button and the slider.", "info");
  };
  v.src = `/v1/jobs/${enc(jobId)}/video`;
  v.load();
}

function currentTime() {
  return state.useClock ? state.clockT : $("video").currentTime || 0;
}
function isPlaying() {
  const v = $("video");
  return state.useClock ? state.clockPlaying : !v.paused && !v.ended;
}
function seekTo(t) {
  t = Math.max(0, Math.min(state.duration, t));
  if (state.useClock) state.clockT = t;
  else $("video").currentTime = t;
}

function setupControls() {
  $("play").onclick = () => {
    if (state.useClock) {
      if (state.clockT >= state.duration) state.clockT = 0;
      state.clockPlaying = !state.clockPlaying;
    } else {
      const v = $("video");
      v.paused || v.ended ? v.play() : v.pause();
    }
  };
  $("seek").oninput = (e) => seekTo(parseFloat(e.target.value));
  $("arrows").onchange = (e) => state.viewer && state.viewer.send({ type: "arrows", mode: e.target.value });
  let last = performance.now();
  const tick = (now) => {
    if (state.useClock && state.clockPlaying) {
      state.clockT = Math.min(state.duration, state.clockT + (now - last) / 1000);
      if (state.clockT >= state.duration) state.clockPlaying = false;
    }
    last = now;
    if (state.result) {
      const t = currentTime(), playing = isPlaying();
      syncViewer(t, playing, now);
      $("clock").textContent = `${t.toFixed(2)} s`;
      if (document.activeElement !== $("seek")) $("seek").value = t;
      $("play").textContent = playing ? "Pause" : "Play";
      moveCursor(t);
    }
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
}

// The 3D view's playback clock runs on the server: this tab says play (from a time, at a rate)
// and pause (at a time); a seek is a play or pause at the new time. While playing it resyncs
// every RESYNC_MS, and at once when the video drifts from where the server's clock must be
// by more than a frame (a seek, a stall, the end), so the scene follows this tab's own video.
function syncViewer(t, playing, now) {
  if (!state.viewer) return;
  const rate = state.useClock ? 1 : $("video").playbackRate || 1;
  const s = state.sync;
  let due = !s || s.playing !== playing;
  if (!due && playing) {
    const expected = s.t + ((now - s.at) / 1000) * s.rate;
    due = s.rate !== rate || Math.abs(t - expected) > 1 / FPS || now - s.at >= RESYNC_MS;
  } else if (!due) {
    due = Math.round(t * FPS) !== Math.round(s.t * FPS); // paused: a seek to another frame
  }
  if (!due) return;
  state.viewer.send(playing ? { type: "play", t, rate } : { type: "pause", t });
  state.sync = { t, at: now, playing, rate };
  state.syncs += 1;
}

// ------------------------------------------------------------------ plot (uPlot)
function drawPlot(r) {
  const fingers = r.meta.fingers;
  const data = [r.times, ...fingers.map((f) => r.finger_max[f]), r.motion];
  const threshold = r.meta.reflex.threshold;
  const events = r.events;
  const series = [
    { label: "time (s)", value: (u, v) => (v == null ? "" : v.toFixed(2)) },
    ...fingers.map((f, i) => ({ label: f, stroke: FINGER_COLOURS[i % FINGER_COLOURS.length], width: 1.6, scale: "N",
      value: (u, v) => (v == null ? "–" : v.toFixed(3) + " N") })),
    { label: "motion", stroke: "#9aa3ad", width: 1, scale: "grey", value: (u, v) => (v == null ? "" : v.toFixed(1)) },
  ];
  const wrap = $("plotwrap");
  if (state.plot) state.plot.destroy();
  const opts = {
    width: wrap.clientWidth || 800,
    height: 260,
    series,
    // headroom above the peak: neither the peak nor the events' labels drawn on the plot's top edge
    scales: { x: { time: false }, N: { range: (u, lo, hi) => [0, Math.max(hi * 1.15, threshold * 1.25)] }, grey: { range: (u, lo, hi) => [0, Math.max(hi, 1)] } },
    axes: [
      { label: "time (s)" },
      { scale: "N", label: "force (N)" },
      { scale: "grey", side: 1, label: "motion", grid: { show: false } },
    ],
    hooks: {
      draw: [(u) => {
        const ctx = u.ctx;
        ctx.save();
        // the reflex threshold
        const y = u.valToPos(threshold, "N", true);
        ctx.setLineDash([6, 4]);
        ctx.strokeStyle = "#888";
        ctx.beginPath(); ctx.moveTo(u.bbox.left, y); ctx.lineTo(u.bbox.left + u.bbox.width, y); ctx.stroke();
        ctx.setLineDash([]);
        // reflex events: a red tick at the top, labelled with the finger
        ctx.fillStyle = "#d12"; ctx.strokeStyle = "#d12"; ctx.font = `${11 * devicePixelRatio}px sans-serif`;
        let labelEnd = -Infinity; // where the last label drawn ends: a label that would overlap it is left out
        state.labelsDrawn = 0; // (the tests read it)
        for (const e of events) {
          const x = u.valToPos(e.time, "x", true);
          ctx.beginPath(); ctx.moveTo(x, u.bbox.top); ctx.lineTo(x, u.bbox.top + u.bbox.height); ctx.globalAlpha = 0.35; ctx.stroke();
          ctx.globalAlpha = 1;
          // (the tick stays; the table below lists every event)
          if (x + 3 < labelEnd + 4 * devicePixelRatio) continue;
          ctx.fillText(e.finger_name, x + 3, u.bbox.top + 12 * devicePixelRatio);
          labelEnd = x + 3 + ctx.measureText(e.finger_name).width;
          state.labelsDrawn += 1;
        }
        ctx.restore();
      }],
    },
  };
  state.plot = new uPlot(opts, data, $("plot"));
  state.plot.root.setAttribute("role", "img");
  state.plot.root.setAttribute("aria-label", `Largest taxel force of each finger (${fingers.join(", ")}) and the video's motion over `
    + `${r.meta.duration_s.toFixed(1)} s; reflex threshold ${threshold} N; ${events.length} reflex event${events.length === 1 ? "" : "s"} (listed below)`);
  state.plot.over.addEventListener("click", (e) => {
    const t = state.plot.posToVal(e.offsetX, "x");
    seekTo(t);
  });
  window.onresize = () => state.plot && state.plot.setSize({ width: wrap.clientWidth, height: 260 });
}

function moveCursor(t) {
  const u = state.plot;
  if (!u) return;
  const c = $("cursor");
  const x = u.valToPos(t, "x");
  c.style.left = `${u.over.offsetLeft + x}px`;
  c.style.top = `${u.over.offsetTop}px`;
  c.style.height = `${u.over.clientHeight}px`;
}

function fillEvents(events) {
  const body = $("events").tBodies[0];
  body.innerHTML = "";
  $("no-events").classList.toggle("hidden", events.length > 0);
  for (const e of events) {
    const tr = body.insertRow();
    tr.className = "clickable";
    // the row stays a row (a screen reader reads the table as one); its time is a button, for the keyboard,
    // whose name begins with the time it shows
    const seek = document.createElement("button");
    seek.className = "link";
    seek.textContent = e.time.toFixed(2);
    seek.setAttribute("aria-label", `${e.time.toFixed(2)} s: seek to ${e.finger_name}'s reflex`);
    tr.insertCell().appendChild(seek);
    for (const v of [e.finger_name, e.force.toFixed(3), e.peak.toFixed(3)]) tr.insertCell().textContent = v;
    // a click anywhere on the row seeks, the button's own (Enter, Space) too
    tr.onclick = () => {
      seekTo(Math.max(0, e.time - 0.3));
      // the table is below the video and the 3D hand: bring them on screen to see the flick
      document.querySelector("#results .grid").scrollIntoView({ behavior: "smooth", block: "start" });
    };
  }
}

// ------------------------------------------------------------------ jobs
// The list is drawn again every JOBS_REFRESH_MS while one of its jobs is queued or running (jobs of
// other tabs and other people move on too), and no more once none is.
async function listJobs() {
  clearTimeout(state.jobsTimer);
  state.jobsTimer = null;
  let list;
  try {
    list = await MT.getJSON("/v1/jobs?limit=15");
  } catch (e) {
    return; // the page's own error box speaks for the important failures
  }
  const body = $("jobs").tBodies[0];
  // drawn anew: a link or button of the list that has the keyboard's focus gets it back in the new list
  const had = body.contains(document.activeElement) ? document.activeElement : null;
  const refocus = had && { job: had.closest("tr").dataset.job, sel: had.tagName === "A" ? "a" : "button" };
  body.innerHTML = "";
  $("no-jobs").classList.toggle("hidden", list.jobs.length > 0);
  for (const j of list.jobs) {
    const tr = body.insertRow();
    tr.dataset.job = j.id;
    tr.insertCell().textContent = new Date(j.created * 1000).toLocaleString();
    tr.insertCell().textContent = j.filename || j.id.slice(0, 8);
    const st = tr.insertCell();
    st.className = "state";
    st.textContent = j.state === "failed" ? `failed: ${j.error}` : j.state === "running" ? `running ${Math.round(j.progress * 100)}%` : j.state;
    const cell = tr.insertCell();
    cell.className = "actions";
    const opens = j.state !== "failed"; // a done job opens its result; a queued or running one, its progress
    if (opens) {
      const a = document.createElement("a");
      a.href = `/?job=${enc(j.id)}`;
      a.textContent = j.state === "done" ? "open" : "follow";
      cell.appendChild(a);
    }
    const del = document.createElement("button");
    del.className = "secondary small";
    del.textContent = "delete";
    del.setAttribute("aria-label", `delete the job of ${j.filename || j.id}`);
    del.onclick = (ev) => { ev.stopPropagation(); deleteJob(j); };
    cell.appendChild(del);
    if (opens) tr.className = "clickable";
    tr.onclick = (ev) => { if (opens) { ev.preventDefault(); openJob(j.id); } };
  }
  const again = refocus && [...body.rows].find((tr) => tr.dataset.job === refocus.job);
  if (again && again.querySelector(refocus.sel)) again.querySelector(refocus.sel).focus();
  if (list.jobs.some((j) => j.state === "queued" || j.state === "running")) state.jobsTimer = setTimeout(listJobs, JOBS_REFRESH_MS);
}

async function deleteJob(j) {
  if (!confirm(`Delete “${j.filename || j.id}”, its upload and its result? Links to it stop working, for everyone.`)) return;
  let resp;
  try {
    resp = await fetch(`/v1/jobs/${enc(j.id)}`, { method: "DELETE", credentials: "same-origin" });
  } catch (e) {
    return fail(MT.UNREACHABLE);
  }
  if (!resp.ok && resp.status !== 404) return fail(`The job was not deleted: ${await MT.apiError(resp)}`);
  if (state.job && state.job.id === j.id) closeResult(); // the result on screen is gone
  if (new URLSearchParams(location.search).get("job") === j.id) history.replaceState(null, "", "/");
  await listJobs();
  // the row, and the button pressed in it, are gone: the keyboard's focus goes to the list (with none left,
  // to the upload's button), not to the page's top
  if (!document.activeElement || document.activeElement === document.body) ($("jobs").tBodies[0].rows.length ? $("jobs") : $("choose-file")).focus();
}

function closeResult() {
  const id = state.job && state.job.id, hadFocus = $("results").contains(document.activeElement);
  $("video").pause();
  $("results").classList.add("hidden");
  state.job = state.result = null; // the clock loop stops sending the 3D view this job's time
  // "Uploaded … / Processing: done" above told of this result: it goes with it
  if (id && state.boxJob === id && !state.uploading) $("upload-box").classList.add("hidden");
  if (hadFocus) $("choose-file").focus(); // not left on a control now hidden (the page's top)
}

// Back and Forward: the address bar names the job (or none) to show
window.addEventListener("popstate", () => {
  const jobId = new URLSearchParams(location.search).get("job");
  clearError();
  if (jobId) return openJob(jobId, true);
  stopFollowing();
  closeResult();
  if (!state.uploading) $("upload-box").classList.add("hidden"); // nor a job's progress that is no longer followed
});

setupChoose();
setupControls();
listJobs();
const wanted = new URLSearchParams(location.search).get("job");
if (wanted) openJob(wanted, true);
