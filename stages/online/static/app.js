/* The Competency UI: one frame in (drop, file picker or gallery), its competency assessment out; the
   frames assessed form one stream, whose window verdict is shown beside the frame's familiarity.
   Plain DOM, no dependencies. The API: POST /assess, GET /gallery, GET /gallery/{id}.png, GET /health. */
"use strict";

const CONTINUE = "continue normal operation";
const OVERRIDE = "manual override recommended";
const GROUPS = ["train world", "test world", "sensor fault"];
const TIMING_KEYS = ["classifier", "encoder", "similarity", "assessment", "total"];
const MAX_STRATEGIES = 3;   // the similar experiences' strategies listed (the rest counted)

const $ = (sel) => document.querySelector(sel);
let requestSeq = 0;          // only the latest request's answer is shown
let imageUrl = null;
/* The stream: the service keeps none (any worker may answer), so the page keeps its frames'
   familiarities and sends them with each frame. Only an answer that is shown joins the stream. */
let stream = [];             // familiarities of the current stream's frames, oldest first
let streamEpoch = 0;         // bumped by "New stream": an answer to an older stream's request stays out
let sequenceRun = 0;         // bumped by any new input: a running several-file stream stops
let windowFrames = null;     // the window's length N (GET /health); until known, the whole stream is sent
const MAX_HISTORY = 1000;

/* -- small helpers ------------------------------------------------------------------------- */
function el(tag, attrs, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "class") node.className = v;
    else if (k === "text") node.textContent = v;
    else if (k.startsWith("data-") || k.startsWith("aria-") || k === "role" || k === "title") node.setAttribute(k, v);
    else node[k] = v;
  }
  for (const c of children.flat(Infinity)) {
    if (c === null || c === undefined || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

function fill(target, ...children) {
  const node = typeof target === "string" ? $(target) : target;
  node.replaceChildren(...children.flat(Infinity).filter((c) => c !== null && c !== undefined && c !== false));
  return node;
}

/* a percentage as the statements write it (one decimal) */
const pct = (x) => `${(100 * x).toFixed(1)} %`;
const clamp01 = (x) => Math.max(0, Math.min(1, Number(x) || 0));

function bar(fraction, cls, label) {
  const f = clamp01(fraction);
  return el("div", { class: `bar ${cls || ""}`, role: "img", "aria-label": label || pct(f) },
    el("span", { class: "bar-fill", style: `width:${(100 * f).toFixed(1)}%` }));
}

function badge(text, cls) {
  return el("span", { class: `badge ${cls || ""}`, text });
}

/* -- errors -------------------------------------------------------------------------------- */
function showError(message) {
  const box = $("#error");
  if (!message) {
    box.hidden = true;
    box.textContent = "";
    return;
  }
  fill(box, el("strong", { text: "Error: " }), message);
  box.hidden = false;
}

async function errorMessage(resp) {
  let detail = null;
  try {
    const body = await resp.json();
    detail = body && body.detail !== undefined ? body.detail : body;
  } catch (_) {
    try { detail = await resp.text(); } catch (_e) { detail = null; }
  }
  if (Array.isArray(detail)) {     // a validation error: a list of {loc, msg}
    detail = detail.map((d) => (d && d.msg ? `${(d.loc || []).join(".")}: ${d.msg}` : JSON.stringify(d))).join("; ");
  } else if (detail && typeof detail === "object") {
    detail = JSON.stringify(detail);
  }
  return `${resp.status} ${resp.statusText || ""}`.trim() + (detail ? ` — ${detail}` : "");
}

/* -- the state of the result area ---------------------------------------------------------- */
function setState(state, source) {
  const main = $("#result");
  main.dataset.state = state;
  if (source !== undefined) main.dataset.source = source;
  main.setAttribute("aria-busy", state === "loading" ? "true" : "false");
}

function showImage(blob, caption) {
  if (imageUrl) URL.revokeObjectURL(imageUrl);
  imageUrl = URL.createObjectURL(blob);
  const img = $("#image");
  $("#image-empty").textContent = "The browser cannot display this file";
  img.src = imageUrl;
  img.alt = caption;
  img.hidden = false;
  $("#image-empty").hidden = true;
  $("#image-caption").textContent = caption;
  $("#image-caption").title = caption;
}

function markSelected(frameId) {
  for (const item of document.querySelectorAll(".gallery-item")) {
    const on = frameId !== null && item.dataset.frameId === String(frameId);
    item.classList.toggle("selected", on);
    item.setAttribute("aria-pressed", on ? "true" : "false");
  }
}

function showLoading() {
  const d = $("#decision");
  d.className = "panel decision pending";
  fill(d.querySelector(".decision-text"), "Assessing…");
  fill(d.querySelector(".decision-reasons"));
}

/* -- the assessment ------------------------------------------------------------------------ */
async function assess(blob, filename, meta) {
  const seq = ++requestSeq;
  const source = meta ? `gallery:${meta.frame_id}` : `upload:${filename}`;
  showError(null);
  setState("loading", source);
  markSelected(meta ? meta.frame_id : null);
  showImage(blob, meta ? `Frame ${meta.frame_id} · ${meta.group}` : filename);
  showLoading();
  const epoch = streamEpoch;
  const form = new FormData();
  form.append("image", blob, filename);
  const keep = windowFrames ? Math.max(0, windowFrames - 1) : MAX_HISTORY;   // older frames cannot count
  form.append("stream_familiarity", JSON.stringify(keep ? stream.slice(-keep) : []));
  let resp;
  try {
    resp = await fetch("/assess", { method: "POST", body: form });
  } catch (exc) {
    if (seq !== requestSeq) return;
    showError(`the service cannot be reached (${exc.message})`);
    setState("error");
    clearResult();
    return;
  }
  if (seq !== requestSeq) return;
  if (!resp.ok) {
    showError(await errorMessage(resp));
    setState("error");
    clearResult();
    return;
  }
  let a;
  try {
    a = await resp.json();
  } catch (exc) {
    a = null;
  }
  if (seq !== requestSeq) return;
  if (!a || typeof a.decision !== "string") {
    showError("the service answered, but not with an assessment");
    setState("error");
    clearResult();
    return;
  }
  if (epoch === streamEpoch && Number.isFinite(a.familiarity)) {
    stream.push(a.familiarity);
    if (stream.length > MAX_HISTORY) stream = stream.slice(-MAX_HISTORY);
  }
  render(a, meta);
  renderStreamCount();
  setState("done");
}

/* -- the stream ---------------------------------------------------------------------------- */
function renderStreamCount() {
  const k = stream.length;
  $("#stream-count").textContent = k ? `Stream: ${k} ${k === 1 ? "frame" : "frames"}` : "Stream: no frames yet";
}

function newStream() {
  stream = [];
  streamEpoch += 1;
  renderStreamCount();
  fill("#window", el("span", { class: "muted", text: "— (a new stream)" }));
}

/* the window's verdict: the stream's last N frames (fewer at its start: a partial window) */
function renderWindow(w) {
  if (!w) {
    fill("#window", el("span", { class: "muted", text: "—" }));
    return;
  }
  const familiar = w.verdict === "familiar environment";
  const n = windowFrames || w.frames;
  const how = w.aggregate === "ks"
    ? `KS test of its familiarities against the train world's: log p ${Number(w.score).toFixed(1)}, alarm below ${Number(w.threshold).toFixed(1)}`
    : `mean familiarity ${Number(w.score).toFixed(2)}, alarm below ${Number(w.threshold).toFixed(2)}`;
  fill("#window",
    el("h3", { text: "The environment (this stream)" }),
    el("div", { class: "window-verdict" },
      badge(w.verdict, familiar ? "good" : "bad"),
      w.partial ? badge("partial window", "expr low") : null),
    el("p", { class: "kv" }, "last ", el("strong", { text: `${w.frames} of ${n}` }), " frames"),
    el("p", { class: "note", text: how }));
}

/* no assessment to show (the request failed): no stale fields of an earlier frame either */
function clearResult() {
  const d = $("#decision");
  d.className = "panel decision";
  fill(d.querySelector(".decision-text"), "—");
  fill(d.querySelector(".decision-reasons"));
  for (const id of ["#ml-decision", "#expected-accuracy", "#truth", "#familiarity", "#window", "#strategy", "#conditions"]) {
    fill(id, el("span", { class: "muted", text: "—" }));
  }
  fill("#statements", el("li", { class: "muted", text: "—" }));
  fill("#timings");
  fill("#artifacts");
}

function render(a, meta) {
  renderDecision(a);
  renderMl(a);
  renderTruth(a, meta);
  renderPerformance(a);
  renderFamiliarity(a);
  renderWindow(a.window);
  renderStrategy(a);
  renderConditions(a);
  fill("#statements", (a.statements || []).map((s) => el("li", { text: s })));
  renderTimings(a.timings_ms || {});
  renderArtifacts(a.artifacts || {});
}

function renderDecision(a) {
  const d = $("#decision");
  const override = a.decision === OVERRIDE;
  d.className = `panel decision ${override ? "override" : "continue"}`;
  const text = a.decision.charAt(0).toUpperCase() + a.decision.slice(1);
  fill(d.querySelector(".decision-text"),
    el("span", { class: "decision-icon", "aria-hidden": "true", text: override ? "⚠" : "✔" }), text);
  const reasons = a.reasons || [];
  fill(d.querySelector(".decision-reasons"),
    reasons.length ? ["Because: ", reasons.join(" and "), "."]
                   : ["The frame is familiar and the expected performance is sufficient."]);
}

function renderMl(a) {
  const blocked = a.ml_decision === "blocked";
  fill("#ml-decision",
    badge(a.ml_decision, blocked ? "blocked" : "free"),
    el("span", { class: "ml-p" }, "p(blocked) = ", el("strong", { text: Number(a.p_blocked).toFixed(2) })),
    bar(a.p_blocked, "p-bar", `p(blocked) ${Number(a.p_blocked).toFixed(2)}`));
}

/* a gallery frame's group, property and fault, in words */
function describe(meta) {
  return meta.group + (meta.property ? ` · ${meta.property}` : "") +
    (meta.fault_mode && meta.fault_mode !== "none" ? ` · fault: ${meta.fault_mode}` : "");
}

function renderTruth(a, meta) {
  if (!meta || !meta.truth) {
    fill("#truth", el("span", { class: "muted", text: "unknown (uploaded frame)" }));
    return;
  }
  const right = meta.truth === a.ml_decision;
  fill("#truth",
    badge(meta.truth, meta.truth === "blocked" ? "blocked" : "free"),
    el("span", { class: `verdict ${right ? "right" : "wrong"}` },
      right ? "✔ ML right" : "✘ ML wrong"),
    el("div", { class: "truth-meta", text: describe(meta) }));
}

function renderPerformance(a) {
  fill("#expected-accuracy",
    el("div", { class: "big" }, el("span", { class: "big-value", text: pct(a.expected_accuracy) }),
      badge(a.suitable ? "suitable" : "not suitable", a.suitable ? "good" : "bad")),
    bar(a.expected_accuracy, a.suitable ? "good" : "bad", `expected accuracy ${pct(a.expected_accuracy)}`),
    el("p", { class: "note", text: "Predicted probability that the ML decision is right." }));
}

function renderFamiliarity(a) {
  const hist = a.historical_accuracy === null || a.historical_accuracy === undefined
    ? "—" : pct(a.historical_accuracy);
  const strategies = Object.entries(a.similar_strategies || {}).sort((x, y) => y[1] - x[1]);
  const total = strategies.reduce((s, [, c]) => s + c, 0) || 1;
  fill("#familiarity",
    el("div", { class: "big" },
      el("span", { class: "big-value", text: String(a.similar_count) }),
      el("span", { class: "big-unit", text: a.similar_count === 1 ? "similar experience" : "similar experiences" }),
      badge(a.familiar ? "familiar" : "unfamiliar", `${a.familiar ? "good" : "bad"} corner`)),
    el("p", { class: "kv" }, "Historical accuracy ", el("strong", { class: "nowrap", text: hist })),
    strategies.length
      ? el("div", { class: "mini" },
          el("h3", { text: "Their strategies" }),
          el("ul", { class: "mini-bars", "aria-label": "strategies of the similar experiences" },
            strategies.slice(0, MAX_STRATEGIES).map(([label, count]) => el("li", {},
              el("span", { class: "mini-label", title: label, text: label }),
              bar(count / total, "neutral", `${label}: ${count} of ${total}`),
              el("span", { class: "mini-count", text: String(count) })))),
          strategies.length > MAX_STRATEGIES
            ? el("p", { class: "more", text: `+ ${strategies.length - MAX_STRATEGIES} more` }) : null)
      : el("p", { class: "note", text: "No similar experience in the memory." }));
}

function renderStrategy(a) {
  fill("#strategy",
    el("div", { class: "big" },
      el("span", { class: "strategy-id", text: `#${a.strategy}` }),
      el("span", { class: "strategy-label", text: a.strategy_label })),
    el("p", { class: "kv" }, "probability ", el("strong", { text: Number(a.strategy_probability).toFixed(2) })),
    bar(a.strategy_probability, "neutral", `strategy probability ${Number(a.strategy_probability).toFixed(2)}`),
    el("p", { class: "note", text: "How the classifier decides here (a cluster of its activations)." }));
}

function conditionList(title, conds) {
  const items = (conds || []).map((c) => {
    const up = c.effect === "raises";
    const expression = c.expression || "typical";
    return el("li", { class: "cond" },
      el("span", { class: `effect ${up ? "up" : "down"}`, title: `SHAP ${Number(c.shap).toFixed(3)} (log-odds)` },
        el("span", { "aria-hidden": "true", text: up ? "▲ " : "▼ " }), c.effect),
      badge(expression, `expr ${expression}`),
      el("span", { class: "cond-name", title: `${c.feature} = ${Number(c.value).toFixed(3)}`, text: c.name }));
  });
  return el("div", { class: "cond-group" },
    el("h3", { text: title }),
    items.length ? el("ul", { class: "cond-list" }, items) : el("p", { class: "muted", text: "none" }));
}

function renderConditions(a) {
  fill("#conditions",
    conditionList("Why this expected accuracy", a.performance_conditions),
    conditionList("Why this strategy", a.strategy_conditions));
}

function renderTimings(t) {
  const parts = TIMING_KEYS.filter((k) => t[k] !== undefined)
    .map((k) => el("span", { class: k === "total" ? "t total" : "t" }, `${k} `, el("b", { text: `${Number(t[k]).toFixed(1)} ms` })));
  fill("#timings", parts.length ? ["Timings per frame: ", parts] : []);
}

/* which artifacts made this assessment: each DVC hash was checked against dvc.lock before loading */
function renderArtifacts(h) {
  const parts = Object.entries(h).map(([k, v]) => el("span", { class: "t" }, `${k} `, el("code", { text: String(v) })));
  fill("#artifacts", parts.length ? ["Artifacts (DVC hashes): ", parts] : []);
}

/* -- input: drop zone, file picker -------------------------------------------------------- */
async function handleFiles(files) {
  const list = Array.from(files || []);
  const run = ++sequenceRun;
  if (list.length === 1) {
    assess(list[0], list[0].name || "upload.png", null);
    return;
  }
  if (!list.length) return;
  // several frames: a new stream, one frame after the other in file-name order (as `caml assess DIR`)
  list.sort((x, y) => (x.name < y.name ? -1 : x.name > y.name ? 1 : 0));
  newStream();
  for (const file of list) {
    if (run !== sequenceRun) return;          // the user moved on: stop here
    await assess(file, file.name || "upload.png", null);
  }
}

function setupImage() {
  const img = $("#image");
  img.addEventListener("error", () => { img.hidden = true; $("#image-empty").hidden = false; });
}

function setupDrop() {
  const drop = $("#drop");
  const file = $("#file");
  for (const ev of ["dragenter", "dragover"]) {
    drop.addEventListener(ev, (e) => { e.preventDefault(); drop.classList.add("over"); });
  }
  for (const ev of ["dragleave", "dragend"]) {
    drop.addEventListener(ev, () => drop.classList.remove("over"));
  }
  drop.addEventListener("drop", (e) => {
    e.preventDefault();
    drop.classList.remove("over");
    handleFiles(e.dataTransfer && e.dataTransfer.files);
  });
  // a click anywhere in the zone opens the picker (the label and the input do so themselves)
  drop.addEventListener("click", (e) => {
    if (!e.target.closest("label, input")) file.click();
  });
  file.addEventListener("change", () => { const files = Array.from(file.files); file.value = ""; handleFiles(files); });
  $("#stream-reset").addEventListener("click", () => { sequenceRun += 1; newStream(); });
  // a frame dropped beside the zone should not navigate away from the page
  window.addEventListener("dragover", (e) => e.preventDefault());
  window.addEventListener("drop", (e) => e.preventDefault());
}

/* -- the gallery --------------------------------------------------------------------------- */
async function openGalleryItem(meta) {
  sequenceRun += 1;
  let resp;
  try {
    resp = await fetch(`/gallery/${meta.frame_id}.png`);
  } catch (exc) {
    showError(`the service cannot be reached (${exc.message})`);
    return;
  }
  if (!resp.ok) {
    showError(await errorMessage(resp));
    return;
  }
  assess(await resp.blob(), `frame-${meta.frame_id}.png`, meta);
}

/* a property's or fault's name for a thumbnail caption: lava_ground → lava, sensor_noise → noise */
function shortName(name) {
  return String(name || "").replace(/_ground$/, "").replace(/^sensor_/, "").replace(/_/g, " ");
}

/* the camera's frame size (what /assess takes), from a gallery frame */
function frameSizeHint(e) {
  const { naturalWidth: w, naturalHeight: h } = e.target;
  if (w && h) $("#drop-hint").textContent = `PNG or JPEG, ${w} × ${h} pixels`;
}

async function loadGallery() {
  const box = $("#gallery");
  let items;
  try {
    const resp = await fetch("/gallery");
    if (!resp.ok) throw new Error(await errorMessage(resp));
    items = await resp.json();
  } catch (exc) {
    fill(box, el("p", { class: "muted", text: `The gallery is not available (${exc.message}).` }));
    return;
  }
  if (!items.length) {
    fill(box, el("p", { class: "muted", text: "No example frames (the pipeline's reporting frames are missing)." }));
    return;
  }
  const groups = [...GROUPS, ...new Set(items.map((i) => i.group).filter((g) => !GROUPS.includes(g)))];
  fill(box, groups.map((group) => {
    const members = items.filter((i) => i.group === group);
    if (!members.length) return null;
    return el("section", { class: "gallery-group", "aria-label": group },
      el("h3", { text: group }),
      el("div", { class: "gallery-grid" }, members.map((m) => {
        const detail = m.group === "sensor fault" && m.fault_mode && m.fault_mode !== "none" ? m.fault_mode : m.property;
        const label = `Frame ${m.frame_id}, ${m.group}, ${detail}, truth ${m.truth}`;
        const button = el("button", {
          class: "gallery-item", type: "button", title: label, "aria-label": label, "aria-pressed": "false",
          "data-frame-id": String(m.frame_id), "data-group": m.group,
        },
        el("span", { class: "thumb" },
          el("img", { src: `/gallery/${m.frame_id}.png`, alt: "", loading: "lazy", width: 72, height: 72 }),
          el("span", { class: `dot ${m.truth}`, "aria-hidden": "true" })),
        el("span", { class: "gallery-caption", text: shortName(detail) }));
        button.addEventListener("click", () => openGalleryItem(m));
        button.querySelector("img").addEventListener("load", frameSizeHint, { once: true });
        return button;
      })));
  }));
}

async function loadHealth() {
  try {
    const resp = await fetch("/health");
    if (!resp.ok) return;
    const h = await resp.json();
    $("#health").textContent = `encoder ${h.encoder_version} · ${h.stored_experiences} stored experiences`;
    if (h.window && Number.isInteger(h.window.frames) && h.window.frames >= 1) windowFrames = h.window.frames;
  } catch (_) { /* the assessment itself reports an unreachable service */ }
}

document.addEventListener("DOMContentLoaded", () => {
  setupImage();
  setupDrop();
  loadGallery();
  loadHealth();
});
