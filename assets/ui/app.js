// The live pages of rssi-locator: plain JavaScript and SVG, no libraries,
// served by the binary itself. `/ui/` lists the sessions; `/ui/sessions/{id}`
// follows one session through its event stream (GET /v1/sessions/{id}/events).
// On a server that requires API keys the page asks for one (a `read` key is
// enough), keeps it in this tab's sessionStorage and sends it as
// `Authorization: Bearer <key>` with every request, the stream included.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
/** Plot size in SVG units (the viewBox of #plot). */
const PLOT_W = 800;
const PLOT_H = 600;
const PLOT_PAD = 36;
/** How often the list page re-reads the session list, ms. */
const LIST_REFRESH_MS = 3000;
/** Wait before the event stream reconnects after it was cut, ms. */
const RECONNECT_MS = 1000;
/** Where the API key typed into the page is kept: this tab only, gone when it closes. */
const KEY_STORAGE = "rssi-locator.api-key";

function apiKey() {
  try {
    return sessionStorage.getItem(KEY_STORAGE) || "";
  } catch (e) {
    return "";
  }
}

/** `extra` headers plus the API key's `Authorization`, when one was given. */
function authHeaders(extra) {
  const headers = Object.assign({}, extra);
  const key = apiKey();
  if (key) headers.authorization = `Bearer ${key}`;
  return headers;
}

/** The server wants a (valid) key: show the key form and why. */
function askForKey(detail) {
  const form = document.getElementById("key-form");
  form.hidden = false;
  document.getElementById("key-reason").textContent = detail || "this server requires an API key";
  setConnection("API key needed", "down");
}

function setUpKeyForm() {
  const form = document.getElementById("key-form");
  const forget = document.getElementById("key-forget");
  forget.hidden = !apiKey();
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    const key = document.getElementById("api-key").value.trim();
    if (!key) return;
    sessionStorage.setItem(KEY_STORAGE, key);
    location.reload();
  });
  forget.addEventListener("click", () => {
    sessionStorage.removeItem(KEY_STORAGE);
    location.reload();
  });
}

/** An answer that is not 2xx as an Error with the problem's code and detail
 * (a 401 also shows the key form). */
async function failure(response) {
  const body = await response.json().catch(() => ({}));
  if (response.status === 401) askForKey(body.detail);
  const error = new Error(`${response.status} ${body.code || ""}: ${body.detail || response.statusText}`);
  error.status = response.status;
  return error;
}

/** GET `path` as JSON; a problem document becomes an Error with its detail. */
async function getJson(path) {
  const response = await fetch(path, { headers: authHeaders({ accept: "application/json" }) });
  if (!response.ok) throw await failure(response);
  return response.json();
}

function el(name, attrs, text) {
  const node = document.createElement(name);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, v);
  if (text !== undefined) node.textContent = text;
  return node;
}

function svg(name, attrs) {
  const node = document.createElementNS(SVG_NS, name);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, String(v));
  return node;
}

function fmt(v, digits = 1) {
  return typeof v === "number" && Number.isFinite(v) ? v.toFixed(digits) : "–";
}

function xy(p) {
  return p ? `${fmt(p.x_m)}, ${fmt(p.y_m)}` : "–";
}

function showError(message) {
  const node = document.getElementById("error");
  node.textContent = message;
  node.hidden = false;
}

function setConnection(text, kind) {
  const node = document.getElementById("connection");
  node.textContent = text;
  node.className = `badge ${kind}`;
}

// ------------------------------------------------------------------ list

async function refreshList() {
  try {
    const page = await getJson("/v1/sessions?limit=500");
    const body = document.querySelector("#sessions tbody");
    body.replaceChildren();
    for (const s of page.items) {
      const row = el("tr", { "data-session": s.id });
      const link = el("a", { href: `/ui/sessions/${encodeURIComponent(s.id)}` }, s.id);
      const first = el("td");
      first.append(link);
      row.append(
        first,
        el("td", {}, s.uav_id),
        el("td", {}, s.status),
        el("td", {}, s.estimator),
        el("td", { class: "num" }, String(s.legs_ingested)),
        el("td", { class: "num" }, xy(s.estimate && s.estimate.position)),
        el("td", {}, s.updated_at),
      );
      body.append(row);
    }
    document.getElementById("empty").hidden = page.items.length > 0;
    setConnection(`${page.total} sessions`, "live");
  } catch (e) {
    if (e.status !== 401) setConnection("unreachable", "down");
    showError(String(e.message || e));
  }
}

function listPage() {
  refreshList();
  setInterval(refreshList, LIST_REFRESH_MS);
}

// --------------------------------------------------------------- session

/** What the session page knows, built from the event stream. */
const state = {
  id: null,
  session: null,
  /** sequence -> { outcome, samples (null until fetched) } */
  legs: new Map(),
  waypoint: null,
  status: null,
  lastEventId: null,
};

/** A round length (1, 2 or 5 × 10^n) near `target`. */
function niceLength(target) {
  const exp = Math.pow(10, Math.floor(Math.log10(target)));
  const m = target / exp;
  return (m >= 5 ? 5 : m >= 2 ? 2 : 1) * exp;
}

/** RSSI colour: weak blue to strong red over [lo, hi]. */
function rssiColour(rssi, lo, hi) {
  const t = hi > lo ? (rssi - lo) / (hi - lo) : 0.5;
  return `hsl(${Math.round(240 * (1 - t))}, 85%, 45%)`;
}

function orderedLegs() {
  return [...state.legs.values()].sort((a, b) => a.outcome.sequence - b.outcome.sequence);
}

function renderPlot() {
  const plot = document.getElementById("plot");
  plot.replaceChildren();
  const legs = orderedLegs();
  const samples = legs.flatMap((l) => l.samples || []);
  const estimates = legs.map((l) => l.outcome.estimate);
  const current = estimates.length ? estimates[estimates.length - 1] : null;
  const s = state.session;
  const roi = s && s.config && s.config.roi;
  // Bounds: the ROI, everything flown and estimated, the waypoint, the ellipse.
  const xs = [];
  const ys = [];
  const add = (p) => { if (p) { xs.push(p.x_m); ys.push(p.y_m); } };
  if (roi) { add({ x_m: roi.x_min_m, y_m: roi.y_min_m }); add({ x_m: roi.x_max_m, y_m: roi.y_max_m }); }
  if (s) add(s.start);
  samples.forEach((p) => add(p.position));
  estimates.forEach((e) => add(e.position));
  add(state.waypoint);
  if (current && current.error_ellipse) {
    // An early ellipse may be kilometres wide: frame at most the ROI's size around it.
    const span = roi ? Math.hypot(roi.x_max_m - roi.x_min_m, roi.y_max_m - roi.y_min_m) : 0;
    const r = Math.min(current.error_ellipse.semi_major_m, span);
    add({ x_m: current.position.x_m - r, y_m: current.position.y_m - r });
    add({ x_m: current.position.x_m + r, y_m: current.position.y_m + r });
  }
  if (!xs.length) return;
  let xMin = Math.min(...xs), xMax = Math.max(...xs), yMin = Math.min(...ys), yMax = Math.max(...ys);
  if (xMax - xMin < 1) { xMin -= 1; xMax += 1; }
  if (yMax - yMin < 1) { yMin -= 1; yMax += 1; }
  const scale = Math.min((PLOT_W - 2 * PLOT_PAD) / (xMax - xMin), (PLOT_H - 2 * PLOT_PAD) / (yMax - yMin));
  const ox = (PLOT_W - scale * (xMax - xMin)) / 2;
  const oy = (PLOT_H - scale * (yMax - yMin)) / 2;
  const px = (x) => ox + (x - xMin) * scale;
  const py = (y) => oy + (yMax - y) * scale; // north up

  if (roi) {
    plot.append(svg("rect", {
      class: "roi", x: px(roi.x_min_m), y: py(roi.y_max_m),
      width: (roi.x_max_m - roi.x_min_m) * scale, height: (roi.y_max_m - roi.y_min_m) * scale,
    }));
  }
  if (samples.length > 1) {
    plot.append(svg("polyline", {
      class: "track", id: "track",
      points: samples.map((p) => `${px(p.position.x_m).toFixed(1)},${py(p.position.y_m).toFixed(1)}`).join(" "),
    }));
  }
  const rssi = samples.map((p) => p.rssi_dbm);
  const lo = Math.min(...rssi), hi = Math.max(...rssi);
  const dots = svg("g", { id: "samples" });
  for (const p of samples) {
    const dot = svg("circle", { cx: px(p.position.x_m), cy: py(p.position.y_m), r: 3, fill: rssiColour(p.rssi_dbm, lo, hi) });
    const tip = svg("title");
    tip.textContent = `${fmt(p.rssi_dbm)} dBm at ${xy(p.position)}`;
    dot.append(tip);
    dots.append(dot);
  }
  plot.append(dots);
  if (s) {
    plot.append(svg("rect", { class: "start", x: px(s.start.x_m) - 5, y: py(s.start.y_m) - 5, width: 10, height: 10 }));
  }
  if (state.waypoint) {
    const last = samples.length ? samples[samples.length - 1].position : s && s.start;
    if (last) {
      plot.append(svg("line", { class: "to-waypoint", x1: px(last.x_m), y1: py(last.y_m), x2: px(state.waypoint.x_m), y2: py(state.waypoint.y_m) }));
    }
    const wx = px(state.waypoint.x_m), wy = py(state.waypoint.y_m);
    plot.append(svg("polygon", { class: "waypoint", id: "waypoint-marker", points: `${wx},${wy - 8} ${wx + 8},${wy} ${wx},${wy + 8} ${wx - 8},${wy}` }));
  }
  if (estimates.length > 1) {
    plot.append(svg("polyline", {
      class: "history",
      points: estimates.map((e) => `${px(e.position.x_m).toFixed(1)},${py(e.position.y_m).toFixed(1)}`).join(" "),
    }));
  }
  const history = svg("g", { id: "history" });
  estimates.slice(0, -1).forEach((e) => history.append(svg("circle", { class: "history-point", cx: px(e.position.x_m), cy: py(e.position.y_m), r: 2.5 })));
  plot.append(history);
  if (current) {
    const cx = px(current.position.x_m), cy = py(current.position.y_m);
    const ell = current.error_ellipse;
    if (ell) {
      // orientation_deg is counter-clockwise from east; SVG rotates clockwise (y down).
      plot.append(svg("ellipse", {
        class: "ellipse", id: "ellipse-shape", cx, cy,
        rx: Math.max(ell.semi_major_m * scale, 0.5), ry: Math.max(ell.semi_minor_m * scale, 0.5),
        transform: `rotate(${-ell.orientation_deg} ${cx} ${cy})`,
      }));
    }
    plot.append(svg("path", { class: "estimate", id: "estimate-marker", d: `M${cx - 7},${cy} H${cx + 7} M${cx},${cy - 7} V${cy + 7}` }));
  }
  // Scale bar (bottom left) and north arrow (top right).
  const length = niceLength((PLOT_W - 2 * PLOT_PAD) / scale / 5);
  const bar = length * scale;
  const bx = 16, by = PLOT_H - 16;
  plot.append(svg("path", { class: "scale", id: "scale-bar", d: `M${bx},${by - 6} V${by} H${bx + bar} V${by - 6}` }));
  const label = svg("text", { x: bx + bar / 2, y: by - 9, "text-anchor": "middle" });
  label.textContent = length >= 1000 ? `${length / 1000} km` : `${length} m`;
  plot.append(label);
  const nx = PLOT_W - 24, ny = 14;
  plot.append(svg("polygon", { class: "north", id: "north-arrow", points: `${nx},${ny} ${nx + 8},${ny + 22} ${nx},${ny + 17} ${nx - 8},${ny + 22}` }));
  const n = svg("text", { x: nx, y: ny + 36, "text-anchor": "middle" });
  n.textContent = "N";
  plot.append(n);
  document.getElementById("legend").textContent = samples.length
    ? `Samples coloured by RSSI: blue ${fmt(lo)} dBm … red ${fmt(hi)} dBm. ◇ next waypoint, + estimate with its 95 % ellipse, ● earlier estimates, □ start; dashed box: region of interest.`
    : "No leg yet. □ start, ◇ first waypoint; dashed box: region of interest.";
}

function renderSummary() {
  const legs = orderedLegs();
  const last = legs.length ? legs[legs.length - 1].outcome : null;
  document.getElementById("legs-count").textContent = String(legs.length);
  document.getElementById("status").textContent = state.status ? state.status.status + (state.status.stop_reason ? ` (${state.status.stop_reason.description})` : "") : "–";
  const est = document.getElementById("estimate");
  if (last) {
    est.textContent = xy(last.estimate.position);
    est.dataset.sequence = String(last.sequence);
    est.dataset.xM = String(last.estimate.position.x_m);
    est.dataset.yM = String(last.estimate.position.y_m);
    const ell = last.estimate.error_ellipse;
    document.getElementById("ellipse").textContent = ell ? `${fmt(ell.semi_major_m)} × ${fmt(ell.semi_minor_m)} at ${fmt(ell.orientation_deg)}°` : "–";
  }
  document.getElementById("waypoint").textContent = state.waypoint ? xy(state.waypoint) : "none";
  document.getElementById("last-event").textContent = state.lastEventId === null ? "–" : `#${state.lastEventId}`;
  const body = document.querySelector("#legs tbody");
  body.replaceChildren();
  for (const { outcome: o } of legs) {
    const ell = o.estimate.error_ellipse;
    const row = el("tr", { "data-sequence": String(o.sequence) });
    row.append(
      el("td", { class: "num" }, String(o.sequence)),
      el("td", { class: "num" }, String(o.sample_count)),
      el("td", { class: "num" }, xy(o.leg_estimate.position)),
      el("td", { class: "num" }, fmt(o.leg_estimate.confidence, 3)),
      el("td", { class: "num" }, xy(o.estimate.position)),
      el("td", { class: "num" }, ell ? `${fmt(ell.semi_major_m)} × ${fmt(ell.semi_minor_m)}` : "–"),
      el("td", {}, o.status),
      el("td", {}, o.received_at),
    );
    body.append(row);
  }
}

function render() {
  renderSummary();
  renderPlot();
}

async function fetchSamples(sequence) {
  try {
    const detail = await getJson(`/v1/sessions/${state.id}/legs/${sequence}`);
    const leg = state.legs.get(sequence);
    if (leg) {
      leg.samples = detail.samples;
      renderPlot();
    }
  } catch (e) {
    showError(`leg ${sequence}: ${e.message || e}`);
  }
}

/** One event of the stream: update the page. `true` for the last (`end`). */
function onEvent(type, data) {
  if (type === "leg") {
    const outcome = JSON.parse(data);
    state.legs.set(outcome.sequence, { outcome, samples: null });
    render();
    fetchSamples(outcome.sequence);
  } else if (type === "status") {
    state.status = JSON.parse(data);
    if (state.status.status !== "active") state.waypoint = null;
    render();
  } else if (type === "waypoint") {
    state.waypoint = JSON.parse(data).waypoint;
    render();
  } else if (type === "end") {
    const end = JSON.parse(data);
    setConnection(end.reason === "deleted" ? "session deleted" : "finished", "closed");
    return true;
  }
  return false;
}

/** Read Server-Sent Events from `body` (text/event-stream, as the
 * specification parses it) into `onEvent`; `true` once `end` came, `false`
 * when the connection closed before. */
async function readEvents(body) {
  const reader = body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  let type = "message";
  let data = [];
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return false;
    buffer += value;
    let newline;
    while ((newline = buffer.indexOf("\n")) >= 0) {
      const line = buffer.slice(0, newline).replace(/\r$/, "");
      buffer = buffer.slice(newline + 1);
      if (line === "") {
        const last = data.length > 0 && onEvent(type, data.join("\n"));
        type = "message";
        data = [];
        if (last) {
          reader.cancel().catch(() => {});
          return true;
        }
        continue;
      }
      if (line.startsWith(":")) continue; // a keep-alive comment
      const colon = line.indexOf(":");
      const field = colon < 0 ? line : line.slice(0, colon);
      let text = colon < 0 ? "" : line.slice(colon + 1);
      if (text.startsWith(" ")) text = text.slice(1);
      if (field === "event") type = text;
      else if (field === "data") data.push(text);
      else if (field === "id") state.lastEventId = text;
    }
  }
}

/** Follow the session's event stream with fetch (EventSource cannot send
 * an `Authorization` header), reconnecting after a cut with `Last-Event-ID`
 * as EventSource would, until the `end` event. */
async function follow() {
  for (;;) {
    try {
      const headers = authHeaders({ accept: "text/event-stream" });
      if (state.lastEventId) headers["last-event-id"] = state.lastEventId;
      const response = await fetch(`/v1/sessions/${state.id}/events`, { headers, cache: "no-store" });
      if (!response.ok) {
        const error = await failure(response);
        // A key refused, or a session gone: retrying cannot help.
        if (error.status === 401 || error.status === 403 || error.status === 404) {
          showError(String(error.message));
          return;
        }
        throw error;
      }
      setConnection("live", "live");
      if (await readEvents(response.body)) return;
    } catch (e) {
      // cut or refused for now (e.g. 503 too_many_streams): retry below
    }
    setConnection("reconnecting…", "down");
    await new Promise((resolve) => setTimeout(resolve, RECONNECT_MS));
  }
}

async function sessionPage() {
  state.id = decodeURIComponent(location.pathname.split("/").filter(Boolean).pop() || "");
  try {
    state.session = await getJson(`/v1/sessions/${state.id}`);
  } catch (e) {
    if (e.status !== 401) setConnection("no session", "down");
    showError(String(e.message || e));
    return;
  }
  document.getElementById("title").textContent = `session ${state.session.id}`;
  document.getElementById("uav").textContent = state.session.uav_id;
  document.title = `rssi-locator · ${state.session.uav_id}`;
  render();
  follow();
}

document.addEventListener("DOMContentLoaded", () => {
  setUpKeyForm();
  if (document.body.dataset.page === "session") sessionPage();
  else listPage();
});
