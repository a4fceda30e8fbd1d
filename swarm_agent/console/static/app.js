// nsb-swarm console: draws the frames the server pushes over /ws. Plain JS + SVG, no
// network access beyond this page's own server.
"use strict";
(function () {
  const NS = "http://www.w3.org/2000/svg";
  const $ = (id) => document.getElementById(id);
  const svg = $("field");
  const layers = { trails: $("trails"), links: $("links"), slots: $("slots"), robots: $("robots") };
  const els = new Map(); // robot id -> its SVG elements and table row
  let ws = null, pending = null, drawn = 0, box = null;
  window.consoleFrames = 0;   // frames received (tests read these)
  window.consoleReplies = [];
  window.consoleRenderMs = []; // the last 500 render times (the benchmark reads them)

  function el(tag, attrs, parent) {
    const e = document.createElementNS(NS, tag);
    for (const k in attrs) e.setAttribute(k, attrs[k]);
    if (parent) parent.appendChild(e);
    return e;
  }
  const fmt = (x, d = 3) => (x === null || x === undefined ? "–" : Number(x).toFixed(d));

  // The console's secret token comes in the URL it printed (?token=...). It is kept in this
  // tab's sessionStorage and taken out of the address bar, so that it is not in the history.
  const TOKEN = (function () {
    const q = new URLSearchParams(location.search).get("token");
    if (q) {
      sessionStorage.setItem("swarm-console-token", q);
      history.replaceState(null, "", location.pathname);
    }
    return q || sessionStorage.getItem("swarm-console-token") || "";
  })();

  function connect() {
    if (!TOKEN) { $("link").textContent = "no token: open the URL the console printed"; $("link").className = "bad"; return; }
    ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws?token=" + encodeURIComponent(TOKEN));
    ws.onopen = () => { $("link").textContent = "live"; $("link").className = "good"; };
    ws.onclose = () => {
      $("link").textContent = "disconnected, retrying"; $("link").className = "bad";
      setTimeout(connect, 1000);
    };
    ws.onmessage = (ev) => {
      const msg = JSON.parse(ev.data);
      if (msg.type === "reply") { showReply(msg); return; }
      window.consoleFrame = msg;
      window.consoleFrames += 1;
      if (pending === null) requestAnimationFrame(render);
      pending = msg; // coalesce: only the newest frame is drawn
    };
  }

  function showReply(msg) {
    window.consoleReplies.push(msg);
    const r = $("reply");
    r.textContent = (msg.ok ? "" : "refused: ") + msg.message;
    r.className = msg.ok ? "" : "err";
    document.querySelectorAll("button").forEach((b) => { b.disabled = false; });
  }

  function send(op, extra) {
    if (!ws || ws.readyState !== WebSocket.OPEN) { showReply({ ok: false, message: "not connected" }); return; }
    $("reply").textContent = op + " …"; $("reply").className = "";
    ws.send(JSON.stringify(Object.assign({ op: op }, extra || {})));
  }

  function fitBox(f) {
    let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
    const add = (x, y) => { if (x === null || y === null) return; x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); };
    for (const p of f.curve) add(p[0], p[1]);
    for (const r of f.robots) { if (r.pose) add(r.pose[0], r.pose[1]); }
    if (!isFinite(x0)) { x0 = -10; x1 = 10; y0 = -10; y1 = 10; }
    const pad = 0.08 * Math.max(x1 - x0, y1 - y0, 2) + 0.5;
    const want = [x0 - pad, y0 - pad, x1 + pad, y1 + pad];
    if (box === null) box = want;
    else { // grow at once, shrink slowly: the view does not jump every frame
      box = box.map((v, i) => {
        const grow = i < 2 ? want[i] < v : want[i] > v;
        return grow ? want[i] : v + 0.05 * (want[i] - v);
      });
    }
    svg.setAttribute("viewBox", `${box[0]} ${-box[3]} ${box[2] - box[0]} ${box[3] - box[1]}`);
    drawGrid();
  }

  let gridKey = "";
  function drawGrid() {
    const step = Math.pow(10, Math.floor(Math.log10(Math.max(box[2] - box[0], box[3] - box[1]) / 2)));
    const key = [Math.floor(box[0] / step), Math.floor(box[1] / step), Math.ceil(box[2] / step), Math.ceil(box[3] / step), step].join();
    if (key === gridKey) return;
    gridKey = key;
    const g = $("grid");
    g.replaceChildren();
    for (let x = Math.floor(box[0] / step) * step; x <= box[2]; x += step)
      el("line", { x1: x, y1: box[1], x2: x, y2: box[3], class: Math.abs(x) < 1e-9 ? "axis" : "gridline" }, g);
    for (let y = Math.floor(box[1] / step) * step; y <= box[3]; y += step)
      el("line", { x1: box[0], y1: y, x2: box[2], y2: y, class: Math.abs(y) < 1e-9 ? "axis" : "gridline" }, g);
  }

  function robotEls(id) {
    let e = els.get(id);
    if (e) return e;
    const g = el("g", { class: "robot", "data-id": id }, layers.robots);
    const body = el("g", {}, g);
    el("circle", { r: 0.25 }, body);
    el("line", { x1: 0, y1: 0, x2: 0.3, y2: 0 }, body);
    const label = el("text", { x: 0.3, y: -0.3, transform: "scale(1,-1)" }, g);
    label.textContent = id;
    const row = document.createElement("tr");
    row.innerHTML = "<td></td><td></td><td></td><td></td><td></td>";
    row.cells[0].textContent = id;
    $("robot-table").tBodies[0].appendChild(row);
    e = {
      g: g, body: body, row: row,
      trail: el("polyline", { class: "trail", "data-id": id }, layers.trails),
      link: el("line", { class: "link" }, layers.links),
      slot: el("circle", { class: "slot", r: 0.12, "data-id": id }, layers.slots),
    };
    els.set(id, e);
    return e;
  }

  function render() {
    const f = pending;
    pending = null;
    if (f === null) return;
    const started = performance.now();
    drawn += 1;
    if (drawn === 1) { // the Start button's defaults come from the console's options
      $("start-scenario").value = f.console.scenario;
      $("start-robots").value = f.console.robots;
    }
    fitBox(f);
    $("team").textContent = "team " + f.team + (f.mode ? " (" + f.mode + ")" : "");
    $("clock").textContent = "t = " + fmt(f.t, 2) + " s" + (f.k === null ? "" : ", k = " + f.k) + (f.final ? " (final)" : "");
    const es = $("estop-state");
    es.textContent = f.estop ? "E-STOP ENGAGED" : ""; es.className = f.estop ? "on" : "";
    $("curve").setAttribute("points", f.curve.map((p) => p[0] + "," + p[1]).join(" "));
    const seen = new Set();
    const rows = [];
    for (const r of f.robots) {
      seen.add(r.id);
      const e = robotEls(r.id);
      // alive/lost from the agent's liveliness token; "untracked": fresh data but no token
      // (a replay, or a robot driver that declares none)
      const state = r.alive ? (r.stale ? "stale" : "alive") : (r.stale ? "lost" : "untracked");
      e.g.setAttribute("class", "robot " + state + (r.saturated ? " sat" : ""));
      e.row.className = state + (r.saturated ? " sat" : "");
      e.g.setAttribute("visibility", r.pose ? "visible" : "hidden"); // a command before any state
      if (r.pose) {
        e.g.setAttribute("transform", `translate(${r.pose[0]},${r.pose[1]})`);
        e.body.setAttribute("transform", `rotate(${(r.pose[2] * 180) / Math.PI})`);
        e.g.dataset.x = r.pose[0]; e.g.dataset.y = r.pose[1]; e.g.dataset.theta = r.pose[2];
      }
      e.trail.setAttribute("points", r.trail.map((p) => p[0] + "," + p[1]).join(" "));
      if (r.slot && r.pose) {
        e.slot.setAttribute("cx", r.slot[0]); e.slot.setAttribute("cy", r.slot[1]);
        e.slot.dataset.x = r.slot[0]; e.slot.dataset.y = r.slot[1];
        e.link.setAttribute("x1", r.pose[0]); e.link.setAttribute("y1", r.pose[1]);
        e.link.setAttribute("x2", r.slot[0]); e.link.setAttribute("y2", r.slot[1]);
      }
      const c = e.row.cells;
      const err = r.slot && r.pose ? Math.hypot(r.pose[0] - r.slot[0], r.pose[1] - r.slot[1]) : null;
      c[1].textContent = state + (r.saturated ? ", sat" : "") + (r.estop ? ", stop" : "");
      c[2].textContent = fmt(err);
      c[3].textContent = r.wheels ? fmt(r.wheels[0], 2) + " " + fmt(r.wheels[1], 2) : "–";
      c[4].textContent = r.tasks ? r.tasks.map((a, i) => (a ? i + 1 : "·")).join("") : "–";
      rows.push(e.row);
    }
    for (const [id, e] of els) {
      if (!seen.has(id)) { e.g.remove(); e.trail.remove(); e.link.remove(); e.slot.remove(); e.row.remove(); els.delete(id); }
    }
    const m = f.metrics;
    $("m-robots").textContent = m.robots + " (" + m.live + ")";
    $("m-mean").textContent = fmt(m.mean_slot_error) + " m";
    $("m-max").textContent = fmt(m.max_slot_error) + " m";
    $("m-sep").textContent = fmt(m.min_separation) + " m";
    $("m-sat").textContent = m.saturated_now + " / " + m.saturation_events;
    const p = f.processes;
    $("m-proc").textContent = "world " + (p.world ? "up" : "down") + ", shape " + (p.shape ? "up" : "down") + ", agents " + p.agents;
    const forged = Object.values(f.forged || {}).reduce((a, b) => a + b, 0);
    $("m-drops").textContent = f.drops + (forged ? " (" + forged + " naming another robot)" : "");
    const s = f.shape, tab = $("shape-now");
    if (s) {
      $("shape-seq").textContent = "(seq " + s.seq + ", " + s.profile + ")";
      tab.innerHTML = "";
      const put = (k, v) => { const tr = tab.insertRow(); tr.insertCell().textContent = k; tr.insertCell().textContent = v; };
      put("a, b", fmt(s.a) + ", " + fmt(s.b) + " m (→ " + fmt(s.target.a) + ", " + fmt(s.target.b) + ")");
      put("m", fmt(s.m) + " (→ " + fmt(s.target.m) + ")");
      put("star offset", fmt(s.star_offset) + " m, " + s.star_lobes + " lobes (→ " + fmt(s.target.star_offset) + ")");
      put("centre", fmt(s.center[0]) + ", " + fmt(s.center[1]) + " m");
      put("rotation", fmt(s.rotation) + " rad");
      put("ramp", "from t0 = " + fmt(s.t0, 2) + " s, tau " + fmt(s.tau, 1) + " s");
    }
    $("start").disabled = f.console.owns_team;
    $("stop-team").disabled = !f.console.owns_team;
    window.consoleDrawn = drawn;
    window.consoleRenderMs.push(performance.now() - started);
    if (window.consoleRenderMs.length > 500) window.consoleRenderMs.shift();
  }

  $("estop").onclick = () => send("estop");
  $("release").onclick = () => send("release");
  $("start").onclick = () => send("start", { scenario: $("start-scenario").value, robots: parseInt($("start-robots").value, 10) });
  $("stop-team").onclick = () => send("stop_team");
  $("shape-form").onsubmit = (ev) => {
    ev.preventDefault();
    const body = {};
    for (const input of ev.target.querySelectorAll("input")) if (input.value.trim() !== "") body[input.name] = input.value.trim();
    send("shape", body);
  };
  connect();
})();
