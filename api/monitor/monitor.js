// The pssfarm monitor. Plain JavaScript, no framework, no build step, nothing from a CDN.
//
// How it talks to the API (the same routes as `pssfarm` and any client):
//   - every request carries `Authorization: Bearer <token>`; the token is asked for once and kept
//     in sessionStorage (this tab only), never in a URL or a cookie;
//   - a job's live progress comes from its server-sent events (GET /jobs/{id}/events), read
//     with fetch() because EventSource cannot send the Authorization header; each event that
//     changes the shown frame's tile count refetches that frame's tiles (GET .../tiles);
//   - images and the EXR are fetched with the header too and shown as blob: URLs.
// Every value from the API reaches the page through textContent or attributes, never innerHTML.
"use strict";

const TOKEN_KEY = "pssfarm-token";
const TILE_STATES = ["queued", "rendering", "retried", "done", "failed", "dropped"];
const SAMPLER_COLOURS = { guided: "#f0b429", uniform: "#58a6ff", path: "#8b949e" };
const REFRESH_MS = 2000;

const $ = (id) => document.getElementById(id);

class ApiError extends Error {
  constructor(status, message) { super(message); this.status = status; }
}

// ------------------------------------------------------------------ API ---
function token() { return sessionStorage.getItem(TOKEN_KEY); }

async function api(path, options = {}) {
  const headers = { Authorization: `Bearer ${token()}`, ...(options.headers || {}) };
  const response = await fetch(path, { ...options, headers });
  if (response.status === 401) {
    signOut("The farm refused the token: enter it again.");
    throw new ApiError(401, "the token was refused");
  }
  if (!response.ok) {
    let detail = response.statusText;
    try { detail = (await response.json()).detail ?? detail; } catch (_) { /* not JSON */ }
    throw new ApiError(response.status, typeof detail === "string" ? detail : JSON.stringify(detail));
  }
  return response;
}

const getJson = async (path) => (await api(path)).json();

// Server-sent events over fetch: calls onEvent(name, data) per event until the stream ends.
async function readEvents(path, onEvent, signal) {
  const response = await api(path, { signal });
  const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buffer += value;
    let end;
    while ((end = buffer.indexOf("\n\n")) >= 0) {
      const block = buffer.slice(0, end);
      buffer = buffer.slice(end + 2);
      let name = "message", data = "";
      for (const line of block.split("\n")) {
        if (line.startsWith("event:")) name = line.slice(6).trim();
        else if (line.startsWith("data:")) data += line.slice(5).trim();
      }
      if (data) onEvent(name, JSON.parse(data));
    }
  }
}

// ------------------------------------------------------------- helpers ---
function element(tag, attributes = {}, ...children) {
  const node = document.createElement(tag);
  for (const [key, value] of Object.entries(attributes)) {
    if (key === "class") node.className = value;
    else if (key === "dataset") Object.assign(node.dataset, value);
    else if (key === "style") node.style.cssText = value;  // CSSOM: the page's CSP allows no style attributes
    else if (key.startsWith("on")) node.addEventListener(key.slice(2), value);
    else node.setAttribute(key, value);
  }
  for (const child of children) node.append(child instanceof Node ? child : String(child ?? ""));
  return node;
}

function age(seconds) {
  const s = Math.max(0, Math.round(seconds));
  if (s < 60) return `${s} s`;
  if (s < 3600) return `${Math.floor(s / 60)} min`;
  if (s < 86400) return `${Math.floor(s / 3600)} h ${Math.floor((s % 3600) / 60)} min`;
  return `${Math.floor(s / 86400)} d`;
}

const now = () => Date.now() / 1000;
const statusChip = (status) => element("span", { class: `status ${status}` }, status);

function showOnly(sectionId) {
  for (const id of ["login", "overview", "job"]) $(id).hidden = id !== sectionId;
  $("sign-out").hidden = sectionId === "login";
}

// ---------------------------------------------------------------- login ---
function signOut(message = "") {
  sessionStorage.removeItem(TOKEN_KEY);
  stopPage();
  $("login-error").textContent = message;
  showOnly("login");
}

async function logIn(event) {
  event.preventDefault();
  sessionStorage.setItem(TOKEN_KEY, $("token").value.trim());
  $("token").value = "";
  try {
    await getJson("/jobs?limit=1");
    $("login-error").textContent = "";
    route();
  } catch (error) {
    if (error.status !== 401) signOut(`The farm did not answer: ${error.message}`);
  }
}

// ------------------------------------------------------------ overview ---
function renderJobs(jobs) {
  const body = $("jobs").tBodies[0];
  body.replaceChildren(...jobs.map((job) => element("tr", { dataset: { job: job.id } },
    element("td", {}, element("a", { href: `#/jobs/${job.id}` }, job.name || job.id)),
    element("td", { class: "owner" }, job.owner || "admin"),
    element("td", {}, statusChip(job.status)),
    element("td", {}, `${job.frames_done} / ${job.frames_total}`),
    element("td", {}, element("div", { class: "bar", title: `${job.tiles_done} / ${job.tiles_total} tiles` },
      element("div", { style: `width: ${(100 * job.progress).toFixed(1)}%` }))),
    element("td", { class: "muted" }, age(now() - job.created_at)))));
  $("jobs-empty").hidden = jobs.length > 0;
}

function renderWorkers(workers) {
  $("workers").tBodies[0].replaceChildren(...workers.map((w) => element("tr", { dataset: { worker: w.name } },
    element("td", { title: `${w.host}, pid ${w.pid}, ${w.variant}` }, w.name),
    element("td", {}, statusChip(w.status)),
    element("td", {}, w.job ? element("a", { href: `#/jobs/${w.job}` }, `${w.job.slice(0, 8)} f${w.frame} t${w.tile}`) : "-"),
    element("td", { class: "muted" }, `${age(now() - w.last_seen)} ago`))));
  $("workers-empty").hidden = workers.length > 0;
}

async function refreshOverview() {
  const [jobs, workers] = await Promise.all([getJson("/jobs?limit=50&frames_limit=0"), getJson("/workers")]);
  renderJobs(jobs);
  renderWorkers(workers);
  $("farm-status").textContent = `${workers.length} worker${workers.length === 1 ? "" : "s"}`;
}

async function submitJob(event) {
  event.preventDefault();
  const file = $("submit-scene").files[0];
  const form = new FormData();
  form.append("scene", file, file.name);
  form.append("spec", $("submit-spec").value);
  $("submit-error").textContent = "";
  try {
    const job = await (await api("/jobs", { method: "POST", body: form })).json();
    location.hash = `#/jobs/${job.id}`;
  } catch (error) {
    $("submit-error").textContent = `Not submitted (${error.status}): ${error.message}`;
  }
}

// ----------------------------------------------------------------- job ---
// What the job page shows: the job, the selected frame, and the live follower.
const page = { jobId: null, job: null, frame: null, timer: null, events: null, tilesPending: false,
               tilesAgain: false, maps: null, shownFrameDone: null };

// Leaving a page: its timer and follower stop, and what is still in flight for the job it showed
// finds no job here any more (every job-page update checks page.jobId after its awaits).
function stopPage() {
  clearInterval(page.timer);
  page.timer = null;
  if (page.events) page.events.abort();
  page.events = null;
  Object.assign(page, { jobId: null, job: null, frame: null, maps: null, shownFrameDone: null });
}

// Is the page still showing this job and frame (after an await)?
const stillShowing = (jobId, frame) => page.jobId === jobId && (frame === undefined || page.frame === frame);

function renderJob(job) {
  page.job = job;
  $("job-title").textContent = job.name || job.id;
  const chip = $("job-status");
  chip.textContent = job.status;
  chip.className = `status ${job.status}`;
  $("job-summary").textContent = `${job.id} · by ${job.owner || "admin"} · ${job.scene.name} · ${job.frames_done}/${job.frames_total} frames · ` +
    `${job.tiles_done}/${job.tiles_total} tiles · spp ${job.spec.spp} · submitted ${age(now() - job.created_at)} ago`;
  $("job-error").textContent = job.error || "";
  // What holds it up: the jobs it waits for (after), its owner's cap (held), a frame its full disk cannot take.
  const waits = (job.waiting_on || []).length ? `waiting for job ${job.waiting_on.join(", ")} to be done` : "";
  const blocked = (job.blocklist || []).length ? `workers that keep failing its tiles: ${job.blocklist.join(", ")}` : "";
  $("job-waiting").textContent = [waits, job.held || "", job.waiting_for_worker || "", job.warning || "", blocked]
    .filter(Boolean).join(" · ");
  // The newest failed tile attempts (GET /jobs/{id} keeps the last 50): the last five, newest first.
  $("job-tile-errors").replaceChildren(...(job.errors || []).slice(-5).reverse().map((e) => element("li", {},
    `frame ${e.frame} tile ${e.tile}, attempt ${e.attempt} on ${e.worker}, ${age(now() - e.time)} ago: ${e.error}`)));
  const active = job.status === "queued" || job.status === "running";
  $("job-cancel").disabled = !active;
  $("frames").replaceChildren(...job.frames.map((f) => element("button", {
    type: "button", class: `status ${f.status}${f.frame === page.frame ? " selected" : ""}`,
    dataset: { frame: f.frame, status: f.status }, title: `${f.tiles_done}/${f.tiles_total} tiles`,
    onclick: () => selectFrame(f.frame),
  }, f.frame)));
}

function frameOf(number) { return page.job.frames.find((f) => f.frame === number); }

async function selectFrame(number) {
  page.frame = number;
  page.shownFrameDone = null;
  renderJob(page.job);
  await Promise.all([refreshTiles(), refreshFrameFiles()]);
}

function boxAspect(box, width, height) { box.style.aspectRatio = `${width} / ${height}`; }

async function refreshTiles() {
  const { jobId, frame } = page;
  if (jobId === null || frame === null) return;
  const data = await getJson(`/jobs/${jobId}/frames/${frame}/tiles`);
  if (!stillShowing(jobId, frame)) return;
  const grid = $("tile-grid");
  boxAspect(grid, data.width, data.height);
  const pct = (v, total) => `${(100 * v / total).toFixed(4)}%`;
  grid.replaceChildren(...data.tiles.map((t) => element("div", {
    class: "tile", title: `tile ${t.index}: ${t.status}${t.failures ? `, ${t.failures} failed attempt(s)` : ""}` +
      `${t.worker ? ` on ${t.worker}` : ""}`,
    dataset: { tile: t.index, status: t.status, failures: t.failures },
    style: `left: ${pct(t.x0, data.width)}; top: ${pct(t.y0, data.height)}; ` +
      `width: ${pct(t.width, data.width)}; height: ${pct(t.height, data.height)}`,
  })));
  grid.dataset.frameStatus = data.status;
  $("tiles-frame").textContent = frame;
  const counts = {};
  for (const t of data.tiles) counts[t.status] = (counts[t.status] || 0) + 1;
  $("tiles-counts").textContent = `(${TILE_STATES.filter((s) => counts[s]).map((s) => `${counts[s]} ${s}`).join(", ")})`;
  await refreshLivePreview(data, counts.done || 0);
}

// While the frame renders, its preview is the tiles done so far (GET .../preview), fetched again
// whenever a tile is added; the frame's own preview replaces it once it is written.
async function refreshLivePreview(data, done) {
  const { jobId, frame } = page;
  const shown = `${jobId}:${frame}:${done}`;
  if (data.status === "done" || done === 0 || page.livePreview === shown) return;
  page.livePreview = shown;
  const src = await blobUrl(`/jobs/${jobId}/frames/${frame}/preview`);
  if (!stillShowing(jobId, frame) || page.shownFrameDone === frame) { URL.revokeObjectURL(src); return; }
  const preview = $("preview");
  if (preview.src.startsWith("blob:")) URL.revokeObjectURL(preview.src);
  preview.src = src;
  preview.dataset.liveTiles = done;
  $("exr-link").hidden = true;  // (no EXR before the frame is written)
  $("preview-box").hidden = false;
  $("preview-missing").hidden = true;
}

// Refetch the tiles at most once at a time, however fast the events come; an event that comes
// during a refetch asks for one more after it (else the last change could be missed).
async function scheduleTiles() {
  if (page.tilesPending) { page.tilesAgain = true; return; }
  page.tilesPending = true;
  try {
    do {
      page.tilesAgain = false;
      await refreshTiles();
    } while (page.tilesAgain);
  } finally { page.tilesPending = false; }
}

async function blobUrl(path) { return URL.createObjectURL(await (await api(path)).blob()); }

async function refreshFrameFiles() {
  const jobId = page.jobId;
  if (jobId === null || page.frame === null) return;
  const frame = frameOf(page.frame);
  const done = frame && frame.status === "done";
  if (page.shownFrameDone === page.frame && done) return;
  const live = !done && (page.livePreview || "").startsWith(`${jobId}:${page.frame}:`);
  $("preview-box").hidden = !done && !live;
  $("preview-missing").hidden = done || live;
  $("maps-box").hidden = !done;
  $("maps-missing").hidden = done;
  if (!done) return;
  page.shownFrameDone = page.frame;
  const preview = $("preview");
  const src = await blobUrl(frame.preview);
  if (!stillShowing(jobId, frame.frame)) { URL.revokeObjectURL(src); return; }
  if (preview.src.startsWith("blob:")) URL.revokeObjectURL(preview.src);
  preview.src = src;
  delete preview.dataset.liveTiles;
  $("exr-link").hidden = false;
  const link = $("exr-link");
  link.onclick = async (event) => {  // fetched with the token, saved under the frame's own name
    event.preventDefault();
    const a = element("a", { href: await blobUrl(frame.exr), download: `${jobId}_frame_${frame.frame}.exr` });
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  };
  const maps = await getJson(`/jobs/${jobId}/frames/${frame.frame}/maps`);
  if (!stillShowing(jobId, frame.frame)) return;
  page.maps = maps;
  drawMap();
}

// ------------------------------------------------------------ heat maps ---
// A colour ramp from dark blue through teal to yellow (viridis' end points), t in [0, 1].
const RAMP = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
function ramp(t) {
  const x = Math.min(Math.max(t, 0), 1) * (RAMP.length - 1);
  const i = Math.min(Math.floor(x), RAMP.length - 2), f = x - i;
  const [a, b] = [RAMP[i], RAMP[i + 1]];
  return `rgb(${a.map((v, k) => Math.round(v + f * (b[k] - v))).join(",")})`;
}

function drawMap() {
  const maps = page.maps;
  if (!maps) return;
  const [level, name] = $("map-choice").value.split(":");
  const columns = maps[level];
  const canvas = $("map");
  canvas.width = maps.width;
  canvas.height = maps.height;
  const context = canvas.getContext("2d");
  context.fillStyle = "#000";
  context.fillRect(0, 0, canvas.width, canvas.height);
  const values = columns[name];
  let legend;
  if (name === "sampler") {
    values.forEach((v, i) => {
      context.fillStyle = SAMPLER_COLOURS[v] || "#30363d";
      context.fillRect(columns.x0[i], columns.y0[i], columns.width[i], columns.height[i]);
    });
    const counts = {};
    for (const v of values) counts[v ?? "none"] = (counts[v ?? "none"] || 0) + 1;
    legend = Object.entries(counts).map(([k, n]) => `${k}: ${n} regions`).join(" · ");
  } else {
    const measured = values.filter((v) => v !== null && Number.isFinite(v));
    const low = Math.min(...measured), high = Math.max(...measured);
    values.forEach((v, i) => {
      context.fillStyle = v === null ? "#30363d" : ramp(high > low ? (v - low) / (high - low) : 0.5);
      context.fillRect(columns.x0[i], columns.y0[i], columns.width[i], columns.height[i]);
    });
    legend = measured.length
      ? `${measured.length} ${level}: from ${low.toPrecision(3)} (dark) to ${high.toPrecision(3)} (yellow)` +
        (measured.length < values.length ? `; ${values.length - measured.length} not measured (grey)` : "")
      : `not measured in this frame (${values.length} ${level})`;
  }
  canvas.dataset.cells = values.length;
  $("map-legend").textContent = legend;
}

// -------------------------------------------------------- live updates ---
async function followJob(jobId) {
  const controller = new AbortController();
  page.events = controller;
  while (page.jobId === jobId && !controller.signal.aborted) {
    try {
      await readEvents(`/jobs/${jobId}/events`, (name, data) => onProgress(jobId, name, data).catch((error) => {
        if (stillShowing(jobId) && error.status !== 401) $("job-error").textContent = error.message;
      }), controller.signal);
      return;  // the job ended (its `end` event came and the stream closed)
    } catch (error) {
      if (controller.signal.aborted || error.status === 401) return;
      await new Promise((resolve) => setTimeout(resolve, REFRESH_MS));  // dropped: follow again
    }
  }
}

async function onProgress(jobId, name, data) {
  if (jobId !== page.jobId || !page.job) return;
  const job = page.job;
  Object.assign(job, { status: data.status, tiles_done: data.tiles_done, frames_done: data.frames_done,
                       error: data.error, progress: data.tiles_total ? data.tiles_done / data.tiles_total : 0 });
  let frameChanged = false;
  for (const f of job.frames) {
    const key = String(f.frame);
    if (key in data.frames) { f.status = data.frames[key]; frameChanged ||= f.frame === page.frame; }
    if (key in data.tiles) [f.tiles_done, f.tiles_total] = data.tiles[key];
  }
  renderJob(job);
  if (String(page.frame) in data.tiles || String(page.frame) in data.frames || name === "end") await scheduleTiles();
  if (frameChanged || name === "end") {
    // A frame's files appear when it is done: its URLs come with the job.
    const fresh = await getJson(`/jobs/${jobId}`);
    if (!stillShowing(jobId)) return;
    renderJob(fresh);
    await refreshFrameFiles();
  }
}

async function openJob(jobId) {  // (route() has reset the page: stopPage)
  page.jobId = jobId;
  showOnly("job");
  $("job-action-error").textContent = "";
  const job = await getJson(`/jobs/${jobId}`);
  if (!stillShowing(jobId)) return;
  renderJob(job);
  const first = job.frames.find((f) => f.status !== "done") || job.frames[0];
  await selectFrame(first.frame);
  followJob(jobId);
}

async function jobAction(path, after) {
  $("job-action-error").textContent = "";
  try {
    after(await (await api(path, { method: "POST" })).json());
  } catch (error) {
    $("job-action-error").textContent = `${error.message} (${error.status})`;
  }
}

// -------------------------------------------------------------- routing ---
async function route() {
  stopPage();
  if (!token()) { showOnly("login"); return; }
  const match = location.hash.match(/^#\/jobs\/([0-9a-zA-Z_-]+)$/);
  try {
    if (match) {
      await openJob(match[1]);
    } else {
      showOnly("overview");
      await refreshOverview();
      page.timer = setInterval(() => refreshOverview().catch(() => {}), REFRESH_MS);
    }
  } catch (error) {
    if (error.status !== 401) {
      showOnly(match ? "job" : "overview");
      $(match ? "job-error" : "submit-error").textContent = error.message;
    }
  }
}

document.addEventListener("DOMContentLoaded", () => {
  $("login-form").addEventListener("submit", logIn);
  $("submit-form").addEventListener("submit", submitJob);
  $("sign-out").addEventListener("click", () => signOut());
  $("map-choice").addEventListener("change", drawMap);
  $("job-cancel").addEventListener("click", () => jobAction(`/jobs/${page.jobId}/cancel`, renderJob));
  $("job-resubmit").addEventListener("click",
    () => jobAction(`/jobs/${page.jobId}/resubmit`, (job) => { location.hash = `#/jobs/${job.id}`; }));
  $("tile-legend").replaceChildren(...TILE_STATES.map((s) =>
    element("li", {}, element("span", { class: "tile-swatch", style: `background: var(--${s})` }), s)));
  window.addEventListener("hashchange", route);
  route();
});
