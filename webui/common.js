// What both pages share: the API's errors in words, a session id, the 3D view and its control socket.
"use strict";

const MT = (window.MT = window.MT || {});

// The API answers {"detail": "..."}; a person gets that sentence, never a stack trace.
MT.apiError = async function (resp) {
  let detail = "";
  try {
    const body = await resp.json();
    detail = typeof body.detail === "string" ? body.detail : JSON.stringify(body.detail);
  } catch (e) {
    detail = resp.statusText;
  }
  if (resp.status === 401) return "The server wants its access token: open the share link printed by `mtnet demo`.";
  if (resp.status === 413) return "Too large: " + detail;
  if (resp.status === 503 || resp.status === 429) return "The server is busy: " + detail + " Try again in a few seconds.";
  return detail || `The server answered ${resp.status}.`;
};

MT.UNREACHABLE = "The server cannot be reached. Is `mtnet demo` still running?";

MT.getJSON = async function (url) {
  let resp;
  try {
    resp = await fetch(url, { credentials: "same-origin" });
  } catch (e) {
    throw new Error(MT.UNREACHABLE);
  }
  if (!resp.ok) throw new Error(await MT.apiError(resp));
  return resp.json();
};

MT.show = function (el, text, kind) {
  el.textContent = text;
  // keep the element's own classes (the 3D view's banner is placed by "banner")
  el.classList.remove("hidden", "error", "info");
  el.classList.add("message", kind || "error");
};
MT.hide = (el) => el.classList.add("hidden");

MT.newSession = function () {
  const a = new Uint8Array(12);
  crypto.getRandomValues(a);
  return Array.from(a, (b) => b.toString(16).padStart(2, "0")).join("");
};

// A share link's ?token= has done its work once the page is here (the server answered it with the
// cookie that the page's own requests carry): take it out of the address bar, so that it stays out of
// the history, bookmarks and links copied from there (docs/demo.md, "Tokens and a remote demo").
(function dropTokenFromURL() {
  const url = new URL(location.href);
  if (!url.searchParams.has("token")) return;
  url.searchParams.delete("token");
  history.replaceState(history.state, "", url.pathname + url.search + url.hash);
})();

const CLOCK = new Set(["play", "pause", "seek", "time"]); // the playback messages of the control socket

MT.wsURL = function (path) {
  return (location.protocol === "https:" ? "wss://" : "ws://") + location.host + path;
};

// The 3D view: viser's client in an iframe (through the server's proxy), and a control
// socket that tells the server what this tab shows. Reconnects by itself; says so on screen.
// What a page says of "the shipped model" (its forces run low, the samples it never saw) is hidden when the
// server runs a model of the user's own (samples.json's server.shipped_model).
MT.forModel = (server) => {
  if (server.shipped_model === false) for (const el of document.querySelectorAll(".shipped-only")) el.classList.add("hidden");
};

MT.Viewer = class {
  constructor(frame, banner, session, onMessage) {
    this.frame = frame;
    this.banner = banner;
    this.session = session;
    this.onMessage = onMessage || (() => {});
    this.ws = null;
    this.pending = [];
    this.retry = 0;
    this.closed = false;
    this.lastError = null; // the control socket's last error, shown with its close
    // a view of the palm side, fingers up (scene units: decimetres, hand centred at the origin)
    frame.src = `/viewer/s/${session}/?hideViserLogo&initialCameraPosition=0.6,-0.4,2.6&initialCameraLookAt=0,0,0&initialCameraUp=0,1,0`;
    this.connect();
    setInterval(() => this.fitPanel(), 1000);
  }
  // In a narrow frame (a phone) viser lays its own control panel out as a sheet over the lower
  // half of the view, where it hides the hand; this page has its own controls, so the sheet is
  // hidden there (and shown again if the frame grows wide, e.g. a phone turned sideways).
  fitPanel() {
    let win;
    try {
      win = this.frame.contentWindow;
      if (!win || !win.document.body) return;
    } catch (e) {
      return;
    }
    const doc = win.document;
    const narrow = this.frame.clientWidth < 600;
    const hidden = doc.querySelector("[data-mt-hidden]");
    if (!narrow) {
      if (hidden) hidden.removeAttribute("data-mt-hidden");
      return;
    }
    if (hidden) return;
    if (!doc.getElementById("mt-style")) {
      const st = doc.createElement("style");
      st.id = "mt-style";
      st.textContent = "[data-mt-hidden] { display: none !important; }";
      doc.head.appendChild(st);
    }
    // the sheet: the fixed box around viser's connection status
    const status = [...doc.querySelectorAll("div")].find((e) => e.childElementCount === 0 && /^(Connected|Connecting)/.test(e.textContent.trim()));
    let el = status;
    while (el && win.getComputedStyle(el).position !== "fixed") el = el.parentElement;
    if (el) el.setAttribute("data-mt-hidden", "");
  }
  connect() {
    const ws = (this.ws = new WebSocket(MT.wsURL(`/viewer/control/${this.session}`)));
    ws.onopen = () => {
      this.retry = 0;
      MT.hide(this.banner);
      for (const m of this.pending.splice(0)) ws.send(m);
      if (this.lastJob) ws.send(JSON.stringify({ type: "job", job: this.lastJob }));
    };
    ws.onmessage = (ev) => {
      const m = JSON.parse(ev.data);
      if (m.type === "error") this.lastError = m.detail;
      this.onMessage(m);
    };
    ws.onclose = (ev) => {
      if (this.closed) return;
      this.retry += 1;
      const wait = Math.min(10, this.retry * 2);
      // The server says why before it closes the socket on purpose (1008: the token or the session id,
      // 1013: too many 3D views); that reason stays in the banner, not replaced by "lost".
      const said = (ev.code === 1008 || ev.code === 1013) && this.lastError;
      this.lastError = null;
      // No seconds in it: a number that stood still read as stuck, and one counting down in this live
      // region (role=status) would be read out every second.
      MT.show(this.banner, said
        ? `3D view: ${said}. Trying again… (or reload the page)`
        : "The connection to the 3D view was lost; reconnecting… (or reload the page)");
      setTimeout(() => {
        this.reloadFrame();
        this.connect();
      }, wait * 1000);
    };
  }
  reloadFrame() {
    this.frame.src = this.frame.src;
  }
  send(msg) {
    const text = JSON.stringify(msg);
    if (msg.type === "job") this.lastJob = msg.job;
    if (this.ws && this.ws.readyState === WebSocket.OPEN) this.ws.send(text);
    else if (!CLOCK.has(msg.type)) this.pending.push(text); // the page sends its clock again once the job is loaded
  }
  // For tests and curious users: the viser scene's node names.
  sceneNodes() {
    try {
      return Object.keys(this.frame.contentWindow.__viserSceneTree.getState());
    } catch (e) {
      return [];
    }
  }
};
