// The langcost viewer page: a grid of live envs fed by /ws, a text box that says corrections through /api/say.
// The server sends only what changed; this page keeps the last of each tile and reconnects with back-off.
"use strict";

const $ = (id) => document.getElementById(id);
const view = {
  envs: [], page: 0, pageSize: 16, picked: new Set(), detail: null, readOnly: false,
  tiles: new Map(),        // env -> last tile message parts (frame, status, overlays)
  acks: new Map(),         // env -> {ok, text} of the latest say
  ws: null, backoff: 500, connected: false,
};

function pageEnvs() {
  const start = view.page * view.pageSize;
  return view.envs.slice(start, start + view.pageSize);
}

function sendView() {
  if (view.ws && view.ws.readyState === WebSocket.OPEN) {
    view.ws.send(JSON.stringify({ watch: pageEnvs(), detail: view.detail }));
  }
}

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  view.ws = ws;
  ws.onopen = () => { view.backoff = 500; sendView(); };
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch { return; }
    if (msg.t === "envs") onEnvs(msg);
    else if (msg.t === "tile") onTile(msg);
    else if (msg.t === "error") setConn(false, msg.error);
  };
  ws.onclose = () => {
    setConn(false, "connection to the viewer lost, reconnecting…");
    view.tiles.clear();  // a new connection is sent every tile again
    for (const el of document.querySelectorAll(".tile")) { el.dataset.frames = 0; el.classList.add("stale"); }
    setTimeout(connect, view.backoff);
    view.backoff = Math.min(view.backoff * 2, 8000);
  };
}

function setConn(ok, why) {
  const c = $("conn");
  c.className = "conn " + (ok ? "up" : "down");
  c.textContent = ok ? "live" : (why || "not connected");
  c.title = why || "";
}

function onEnvs(msg) {
  view.readOnly = msg.read_only;
  document.body.classList.toggle("read-only", view.readOnly);
  view.pageSize = msg.page_size || 16;
  setConn(msg.connected && !msg.error, msg.error);
  const changed = JSON.stringify(msg.envs) !== JSON.stringify(view.envs);
  view.envs = msg.envs;
  const pages = Math.max(1, Math.ceil(view.envs.length / view.pageSize));
  if (view.page >= pages) view.page = pages - 1;
  $("summary").textContent = `${view.envs.length} envs`;
  if (changed) { buildGrid(); sendView(); }
}

function buildGrid() {
  const grid = $("grid");
  grid.replaceChildren();
  for (const env of pageEnvs()) grid.appendChild(makeTile(env));
  const pages = Math.max(1, Math.ceil(view.envs.length / view.pageSize));
  $("page-label").textContent = `page ${view.page + 1} / ${pages}`;
  $("prev").disabled = view.page === 0;
  $("next").disabled = view.page >= pages - 1;
  for (const [env, t] of view.tiles) paint(env, t);
}

function makeTile(env) {
  const el = $("tile-template").content.firstElementChild.cloneNode(true);
  el.dataset.env = env;
  el.querySelector(".name").textContent = `env ${env}`;
  const pick = el.querySelector(".pick");
  pick.checked = view.picked.has(env);
  el.classList.toggle("picked", pick.checked);
  pick.onchange = () => {
    if (pick.checked) view.picked.add(env); else view.picked.delete(env);
    el.classList.toggle("picked", pick.checked);
    if (view.picked.size) $("target").value = "selected";
  };
  el.querySelector(".frame").onclick = () => openDetail(env);
  return el;
}

function tileEls(env) {
  return document.querySelectorAll(`.tile[data-env="${env}"]`);
}

function onTile(msg) {
  const t = view.tiles.get(msg.env) || {};
  if ("frame" in msg) { t.frame = msg.frame; t.frames = (t.frames || 0) + 1; }
  if ("status" in msg) t.status = msg.status;
  if ("overlays" in msg) t.overlays = msg.overlays;
  view.tiles.set(msg.env, t);
  paint(msg.env, t);
  if ("detail" in msg && msg.env === view.detail) {
    $("detail-img").src = msg.detail.image || "";
    $("detail-note").textContent = msg.detail.note || "";
  }
}

function statusLine(s) {
  if (!s || !s.mode) return "no status";
  const dist = s.distance === null ? "no task goal" : `${s.distance.toFixed(3)} m to goal`;
  const parts = [dist, s.reached ? "reached" : "not reached"];
  parts.push(s.active.length ? `active: ${s.active.join("; ")}` : "no correction");
  if (s.waiting.length) parts.push(`waiting: ${s.waiting.join("; ")}`);
  if (s.held.length) parts.push(`held: ${s.held.join("; ")}`);
  return parts.join(" · ");
}

function paint(env, t) {
  for (const el of tileEls(env)) {
    if (t.frame) { el.querySelector(".cam").src = t.frame; el.dataset.frames = t.frames; el.classList.remove("stale"); }
    if (t.overlays) {
      el.querySelector(".ov.region").src = t.overlays.region || "";
      el.querySelector(".ov.constraints").src = t.overlays.constraints || "";
    }
    const s = t.status;
    if (s) {
      el.querySelector(".mode").textContent = s.mode ? `${s.mode}${s.seed === null ? "" : ", scene " + s.seed}` : "";
      el.querySelector(".line").textContent = statusLine(s);
      el.querySelector(".notes").textContent = s.notes.join("; ");
      const g = el.querySelector(".goal");
      g.hidden = !s.goal;
      if (s.goal) { g.style.left = `${s.goal[0]}%`; g.style.top = `${s.goal[1]}%`; }
    }
    const a = view.acks.get(env);
    const ack = el.querySelector(".ack");
    ack.textContent = a ? a.text : "";
    ack.className = "ack" + (a ? (a.ok ? " ok" : " bad") : "");
  }
}

function openDetail(env) {
  view.detail = env;
  $("detail").hidden = false;
  $("detail-title").textContent = `env ${env}`;
  $("detail-tile").replaceChildren(makeTile(env));
  $("detail-img").src = "";
  $("detail-note").textContent = "drawing the cost maps…";
  $("detail-preview").replaceChildren();
  const t = view.tiles.get(env);
  if (t) paint(env, t);
  sendView();
  const texts = t && t.status ? t.status.texts : [];
  if (texts.length) previewInDetail(env, texts[texts.length - 1]);
}

// C, M and C*M of the env's latest acting correction, as the model reads it in the env now (applies nothing)
async function previewInDetail(env, text) {
  let r;
  try { r = await api("/api/say", { text, envs: [env], preview: true }); } catch { return; }
  if (view.detail !== env) return;
  const box = $("detail-preview");
  box.replaceChildren();
  const head = document.createElement("div");
  head.textContent = r.ok ? `C, M and C*M of “${text}” as the model reads env ${env} now` : (r.data.error || "");
  box.appendChild(head);
  for (const p of (r.ok && r.data.previews) || []) {
    const img = document.createElement("img");
    img.src = p.image; img.alt = `env ${p.env} ${p.kind}`;
    box.appendChild(img);
  }
}

function closeDetail() {
  view.detail = null;
  $("detail").hidden = true;
  $("detail-tile").replaceChildren();
  sendView();
}

function targets() {
  const how = $("target").value;
  if (how === "selected") return [...view.picked].sort((a, b) => a - b);
  if (how === "one") return [Number($("one-env").value)];
  return [];
}

async function api(path, body) {
  const r = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(body) });
  let data = null;
  try { data = await r.json(); } catch { data = { error: `HTTP ${r.status}` }; }
  return { ok: r.ok, status: r.status, data };
}

function showResult(text, bad) {
  const el = $("say-result");
  el.textContent = text;
  el.classList.toggle("bad", !!bad);
}

async function say(preview) {
  const text = $("text").value.trim();
  const envs = targets();
  if ($("target").value === "selected" && !envs.length) { showResult("select some tiles first", true); return; }
  showResult(preview ? "previewing…" : "sending…");
  let r;
  try { r = await api("/api/say", { text, envs, preview }); }
  catch (e) { showResult(`the viewer did not answer: ${e}`, true); return; }
  if (!r.ok) { showResult(r.data.error || `HTTP ${r.status}`, true); return; }
  const res = r.data;
  if (preview) { showPreviews(res); return; }
  const byEnv = new Map();
  for (const a of res.acks) {
    const part = a.part_text && a.part_text !== res.text ? `${a.part_text}: ` : "";
    const line = a.ok ? `${part}applied (${a.kind}${a.reading ? ", " + a.reading : ""})` : `${part}refused: ${a.error}`;
    const prev = byEnv.get(a.env);
    byEnv.set(a.env, { ok: (prev ? prev.ok : true) && a.ok, text: prev ? `${prev.text}; ${line}` : line });
  }
  view.acks = byEnv;  // a tile the correction did not target shows no ack
  for (const env of new Set([...pageEnvs(), ...byEnv.keys()])) paint(env, view.tiles.get(env) || {});
  showResult(`“${res.text}”: ${res.summary}`, !res.applied);
  askBack(res, envs);
}

// a reading refused only as unsure comes back as a question: one button answers yes (POST /api/confirm)
function askBack(res, envs) {
  const asked = res.acks.find((a) => a.proposal);
  if (!asked || view.readOnly) return;
  const btn = document.createElement("button");
  btn.type = "button"; btn.id = "confirm"; btn.textContent = `Yes: ${asked.proposal}`;
  btn.title = `did you mean: ${asked.proposal}? (apply that reading where it was said)`;
  btn.onclick = async () => {
    btn.disabled = true;
    showResult(`applying “${asked.proposal}”…`);
    let r;
    try { r = await api("/api/confirm", { id: asked.id, envs }); }
    catch (e) { showResult(`the viewer did not answer: ${e}`, true); return; }
    if (!r.ok) { showResult(r.data.error || `HTTP ${r.status}`, true); return; }
    const byEnv = new Map(r.data.acks.map((a) => [a.env, { ok: a.ok, text: a.ok ? `applied (${a.kind}, ${a.reading})` : `refused: ${a.error}` }]));
    view.acks = byEnv;
    for (const env of new Set([...pageEnvs(), ...byEnv.keys()])) paint(env, view.tiles.get(env) || {});
    showResult(`“${asked.proposal}”: ${r.data.summary}`, !r.data.applied);
  };
  $("say-result").append(" ", btn);
}

function showPreviews(res) {
  const box = view.detail !== null ? $("detail-preview") : $("say-result");
  box.replaceChildren();
  const head = document.createElement("div");
  head.textContent = `preview of “${res.text}”: ${res.summary}` + (res.previews ? "" : " (no maps)");
  box.appendChild(head);
  for (const p of res.previews || []) {
    const img = document.createElement("img");
    img.src = p.image; img.alt = `env ${p.env} ${p.kind}`; img.className = "preview"; img.style.maxWidth = "100%";
    box.appendChild(img);
  }
}

async function command(path, body, what) {
  showResult(`${what}…`);
  let r;
  try { r = await api(path, body); } catch (e) { showResult(`the viewer did not answer: ${e}`, true); return; }
  if (!r.ok) { showResult(r.data.error || `HTTP ${r.status}`, true); return; }
  view.acks.clear();
  showResult(`${what}: envs ${(r.data.cleared || r.data.envs || []).join(", ")}`);
}

$("clear").onclick = () => command("/api/clear", { envs: targets() }, "cleared");
$("reset").onclick = () => command("/api/reset", { envs: targets() }, "reset");
$("say-form").onsubmit = (ev) => { ev.preventDefault(); if (!view.readOnly) say(false); };
$("preview").onclick = () => say(true);
$("target").onchange = () => { $("one-env").hidden = $("target").value !== "one"; };
$("prev").onclick = () => { view.page = Math.max(0, view.page - 1); buildGrid(); sendView(); };
$("next").onclick = () => { view.page += 1; buildGrid(); sendView(); };
$("select-page").onclick = () => { for (const e of pageEnvs()) view.picked.add(e); buildGrid(); $("target").value = "selected"; };
$("select-none").onclick = () => { view.picked.clear(); buildGrid(); $("target").value = "all"; };
$("detail-close").onclick = closeDetail;
document.addEventListener("keydown", (ev) => { if (ev.key === "Escape" && view.detail !== null) closeDetail(); });
for (const name of ["goal", "region", "constraints"]) {
  $(`show-${name}`).onchange = (ev) => document.body.classList.toggle(`hide-${name}`, !ev.target.checked);
}
connect();
