// The live fleet view: map, queues, auction rounds, KPIs and the operator's controls.
// State arrives as server-sent events (GET /api/events); every control is a REST call.
import { api, announce, dispatcherSwatch, esc, loadPalette } from "./common.js";
import { el, fmt, lineChart } from "./charts.js";

const $ = (id) => document.getElementById(id);
const short = (id) => (id && id.length > 8 ? id.slice(0, 6) : id);

const view = {
  map: null,        // GET /api/map
  snap: null,       // the last snapshot
  history: [],      // KPI samples of the last hour
  robots: new Map(), // id -> <g> marker
  pick: "start",    // which end a map click sets next
  sig: {},          // signatures of rendered tables (re-render only on change)
  runs: [],
};

// ------------------------------------------------------------------ map

function Y(y) { return view.map.grid[1] - 1 - y; }

function drawGrid() {
  const [W, H] = view.map.grid;
  const svg = $("map");
  svg.setAttribute("viewBox", `-0.6 -0.6 ${W + 0.2} ${H + 0.2}`);
  svg.replaceChildren();
  const grid = el("g", { class: "cells" }, svg);
  for (let x = 0; x < W; x++) {
    for (let y = 0; y < H; y++) {
      el("rect", { x: x - 0.5, y: Y(y) - 0.5, width: 1, height: 1, "data-cell": `${x},${y}` }, grid);
    }
  }
  const st = el("g", { class: "stations" }, svg);
  for (const [name, [x, y]] of Object.entries(view.map.stations || {})) {
    el("rect", { x: x - 0.42, y: Y(y) - 0.42, width: 0.84, height: 0.84, class: "station" }, st);
    const t = el("text", { x, y: Y(y) + 0.38, "text-anchor": "middle", class: "station-label" }, st);
    t.textContent = name;
  }
  el("g", { id: "layer-tasks" }, svg);
  el("g", { id: "layer-routes" }, svg);
  el("g", { id: "layer-robots" }, svg);
  el("g", { id: "layer-pick" }, svg);
  view.robots.clear();
}

function cellOf(evt) {
  const svg = $("map");
  const pt = svg.createSVGPoint();
  pt.x = evt.clientX; pt.y = evt.clientY;
  const p = pt.matrixTransform(svg.getScreenCTM().inverse());
  const [W, H] = view.map.grid;
  const x = Math.round(p.x), y = H - 1 - Math.round(p.y);
  return x >= 0 && y >= 0 && x < W && y < H ? [x, y] : null;
}

function drawPick() {
  const layer = $("layer-pick");
  layer.replaceChildren();
  for (const [end, ix, iy] of [["start", "sx", "sy"], ["end", "ex", "ey"]]) {
    const x = $(ix).value, y = $(iy).value;
    if (x === "" || y === "") continue;
    el("rect", { x: +x - 0.47, y: Y(+y) - 0.47, width: 0.94, height: 0.94, class: `pick pick-${end}` }, layer);
  }
}

function pickCell(cell) {
  const [ix, iy] = view.pick === "start" ? ["sx", "sy"] : ["ex", "ey"];
  $(ix).value = cell[0]; $(iy).value = cell[1];
  announce($("create-msg"), `${view.pick} set to [${cell[0]}, ${cell[1]}]` +
    (view.pick === "start" ? "; click the end cell" : "; choose ability and deadline, then Create task"));
  view.pick = view.pick === "start" ? "end" : "start";
  drawPick();
}

function onMapClick(evt) {
  const cell = cellOf(evt);
  if (cell) pickCell(cell);
}

// Keyboard: arrows move a cursor over the cells, Enter or Space picks the cell under it.
function onMapKey(evt) {
  const [W, H] = view.map.grid;
  const c = view.cursor || (view.cursor = [0, 0]);
  const moves = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, 1], ArrowDown: [0, -1] };
  if (evt.key in moves) {
    const [dx, dy] = moves[evt.key];
    c[0] = Math.max(0, Math.min(W - 1, c[0] + dx));
    c[1] = Math.max(0, Math.min(H - 1, c[1] + dy));
    announce($("create-msg"), `cell [${c[0]}, ${c[1]}]: Enter sets the task's ${view.pick}`);
  } else if (evt.key === "Enter" || evt.key === " ") {
    pickCell([c[0], c[1]]);
  } else {
    return;
  }
  evt.preventDefault();
  drawCursor();
}

function drawCursor() {
  let r = document.getElementById("map-cursor");
  if (!view.cursor) return;
  if (!r) r = el("rect", { id: "map-cursor", width: 1, height: 1, class: "cursor" }, $("layer-pick").parentNode);
  r.setAttribute("x", view.cursor[0] - 0.5);
  r.setAttribute("y", Y(view.cursor[1]) - 0.5);
}

function drawTasks(tasks) {
  const layer = $("layer-tasks");
  layer.replaceChildren();
  for (const t of tasks) {
    const g = el("g", { class: `task st-${t.status}`, "data-task": t.id }, layer);
    el("title", {}, g).textContent =
      `task ${t.id}: ${t.status}, [${t.start}] → [${t.end}], ability ${t.ability}` +
      (t.robot ? `, robot ${t.robot}` : "");
    el("line", { x1: t.start[0], y1: Y(t.start[1]), x2: t.end[0], y2: Y(t.end[1]), class: "task-link" }, g);
    el("circle", { cx: t.start[0], cy: Y(t.start[1]), r: 0.22, class: "task-start" }, g);
    el("rect", { x: t.end[0] - 0.17, y: Y(t.end[1]) - 0.17, width: 0.34, height: 0.34, class: "task-end" }, g);
  }
}

function markerLabel(id) {
  // the id's trailing number (amr-12 -> 12), else its first two characters; at most 3 wide
  const m = /(\d+)$/.exec(id);
  return (m ? String(+m[1]) : id.slice(0, 2)).slice(-3);
}

function drawRobots(robots, tasks) {
  const layer = $("layer-robots");
  const routes = $("layer-routes");
  const cs = view.map.cell_size || 1;
  const byId = new Map(tasks.map((t) => [t.id, t]));
  const seen = new Set();
  routes.replaceChildren();
  for (const r of robots) {
    if (r.status === "removed") continue;
    seen.add(r.id);
    let g = view.robots.get(r.id);
    if (!g) {
      g = el("g", { class: "robot", "data-robot": r.id }, layer);
      el("title", {}, g);
      el("circle", { r: 0.34, class: "body" }, g);
      el("rect", { x: -0.3, y: 0.38, width: 0.6, height: 0.1, class: "bat-bg" }, g);
      el("rect", { x: -0.3, y: 0.38, width: 0.6, height: 0.1, class: "bat" }, g);
      el("text", { y: 0.12, "text-anchor": "middle", class: "robot-label" }, g);
      view.robots.set(r.id, g);
    }
    const x = r.position[0] / cs, y = Y(r.position[1] / cs);
    g.style.transform = `translate(${x}px, ${y}px)`;
    g.setAttribute("data-x", x.toFixed(2));
    g.setAttribute("data-y", y.toFixed(2));
    g.setAttribute("class", `robot ab${r.ability} rs-${r.status}`);
    g.querySelector(".bat").setAttribute("width", (0.6 * Math.max(0, Math.min(1, r.battery))).toFixed(3));
    g.querySelector("text").textContent = markerLabel(r.id);
    const held = r.held.map((id) => byId.get(id)).filter(Boolean);
    g.querySelector("title").textContent =
      `${r.id}: ${r.status}, ability ${r.ability}, battery ${Math.round(100 * r.battery)}%` +
      (held.length ? `, route [${held[0].start}] → [${held[0].end}]` : "");
    if (held.length) {
      const h = held[0];
      let d = `M${x},${y}`;
      if (h.status !== "picked_up") d += `L${h.start[0]},${Y(h.start[1])}`;
      d += `L${h.end[0]},${Y(h.end[1])}`;
      for (const n of held.slice(1)) d += `L${n.start[0]},${Y(n.start[1])}L${n.end[0]},${Y(n.end[1])}`;
      el("path", { d, class: `route ab${r.ability}`, "data-route": r.id }, routes);
    }
  }
  for (const [id, g] of view.robots) {
    if (!seen.has(id)) { g.remove(); view.robots.delete(id); }
  }
}

// ------------------------------------------------------------------ tables

function changed(key, value) {
  const sig = JSON.stringify(value);
  if (view.sig[key] === sig) return false;
  view.sig[key] = sig;
  return true;
}

function setOptions(select, options) {
  // options: [[value, label]]; keep the current choice
  if (!changed(`opt-${select.id}`, options)) return;
  const cur = select.value;
  select.replaceChildren(...options.map(([v, l]) => new Option(l, v)));
  if (options.some(([v]) => v === cur)) select.value = cur;
}

function drawQueue(snap) {
  const queued = snap.tasks.filter((t) => t.status === "queued");
  const K = snap.auctioneer.lookahead;
  setOptions($("assign-robot"), snap.robots.filter((r) => r.status !== "removed")
    .map((r) => [r.id, `${r.id} (ability ${r.ability}, ${r.status})`]));
  if (!changed("queue", [queued.map((t) => t.id), K])) return;
  const body = $("queue").tBodies[0];
  body.innerHTML = queued.map((t, i) => `
    <tr class="${i < K ? "lookahead" : ""}" data-task="${esc(t.id)}">
      <td>${i + 1}${i < K ? ' <span class="tag" title="in the look-ahead window">K</span>' : ""}</td>
      <td><label><input type="radio" name="qsel" value="${esc(t.id)}"
        aria-label="select task ${esc(t.id)}"> <code title="${esc(t.id)}">${esc(short(t.id))}</code></label></td>
      <td>[${t.start}] → [${t.end}]</td><td>${t.ability}</td><td>${fmt(t.deadline, 0)}</td>
      <td><button type="button" class="cancel" data-task="${esc(t.id)}"
        aria-label="cancel task ${esc(t.id)}">Cancel</button></td>
    </tr>`).join("") || `<tr><td colspan="6" class="empty">queue empty</td></tr>`;
  if (view.selected) {
    const r = body.querySelector(`input[value="${CSS.escape(view.selected)}"]`);
    if (r) r.checked = true;
  }
}

function robotRow(r) {
  // one row per robot: its cells are made once and then only their text changes
  const tr = document.createElement("tr");
  tr.dataset.robot = r.id;
  tr.innerHTML = `<th scope="row"><span class="sw ab${r.ability}"></span>${esc(r.id)}</th>
      <td>${r.ability}</td><td class="status"></td>
      <td><span class="bar" aria-hidden="true"><span></span></span> <span class="pct"></span></td>
      <td class="cell"></td><td class="held"></td>`;
  return tr;
}

function updateRow(tr, r) {
  const pct = `${Math.round(100 * r.battery)}%`;
  const status = tr.querySelector(".status");
  status.textContent = r.status + (r.paused ? " (paused)" : "");
  status.className = `status rs-${r.status}`;
  tr.querySelector(".bar > span").style.width = pct;
  tr.querySelector(".pct").textContent = pct;
  tr.querySelector(".cell").textContent = `[${r.cell}]`;
  tr.querySelector(".held").innerHTML =
    r.held.map((id) => `<code title="${esc(id)}">${esc(short(id))}</code>`).join(" → ") || "—";
}

function drawRobotTable(snap) {
  const rows = snap.robots.filter((r) => r.status !== "removed")
    .sort((a, b) => a.id.localeCompare(b.id, undefined, { numeric: true }));
  const body = $("robots").tBodies[0];
  if (changed("robot-ids", rows.map((r) => [r.id, r.ability]))) {
    view.rows = new Map(rows.map((r) => [r.id, robotRow(r)]));
    body.replaceChildren(...view.rows.values());
  }
  for (const r of rows) {
    const tr = view.rows.get(r.id);
    const sig = JSON.stringify([r.status, r.paused, Math.round(r.battery * 100), r.cell, r.held]);
    if (tr.dataset.sig !== sig) {
      tr.dataset.sig = sig;
      updateRow(tr, r);
    }
  }
}

function drawRounds(snap) {
  const ms = snap.matrices || [];
  if (!changed("rounds", ms.map((m) => m.id))) return;
  $("rounds").innerHTML = ms.map((m) => {
    const rows = m.robots.map((r, j) => j).filter((j) => m.bids[j].some((b) => b > 0));
    const head = m.tasks.map((t) => `<th scope="col"><code title="${esc(t)}">${esc(short(t))}</code></th>`).join("");
    const body = rows.map((j) => `<tr><th scope="row">${esc(m.robots[j])}${m.source[j] === "robot" ? "" : " <small>(server)</small>"}</th>${
      m.tasks.map((t, k) => {
        const b = m.bids[j][k], kept = m.kept[j][k], won = m.winners[k] === m.robots[j];
        if (b <= 0) return `<td class="nobid">·</td>`;
        if (kept === 0) return `<td class="zeroed" title="zeroed by the look-ahead rule"><s>${b}</s><span class="sr"> zeroed</span></td>`;
        return `<td class="${won ? "won" : "kept"}">${won ? '★<span class="sr">winner </span>' : ""}${b}</td>`;
      }).join("")}</tr>`).join("");
    const win = m.winners.map((w) => `<td>${w ? esc(w) : "—"}</td>`).join("");
    return `<div class="scroll round" data-round="${m.id}"><table>
      <caption>Round ${m.id} · t ${m.t} · ${dispatcherSwatch(m.dispatcher)}${esc(m.dispatcher)} · ${m.bidding === "server" ? "server bids" : "on-board bids"}</caption>
      <thead><tr><th scope="col">robot \\ task</th>${head}</tr></thead>
      <tbody>${body || `<tr><td colspan="${m.tasks.length + 1}" class="empty">no bids</td></tr>`}</tbody>
      <tfoot><tr><th scope="row">winner</th>${win}</tr></tfoot></table></div>`;
  }).join("") || `<p class="empty">no rounds yet</p>`;
}

// ------------------------------------------------------------------ KPIs

const CHARTS = [
  ["completed_per_hour", "Completed tasks per hour", (v) => fmt(v, 0)],
  ["leadtime_mean", "Mean lead time [steps]", fmt],
  ["delay_mean", "Mean delay [steps]", fmt],
  ["late_rate", "Late rate", (v) => `${Math.round(100 * v)}%`],
  ["norm_distance", "Normalised distance", fmt],
];

function setupCharts() {
  $("charts").innerHTML = CHARTS.map(([key, label]) => `
    <figure><figcaption id="c-${key}">${label}</figcaption>
      <svg class="chart" id="chart-${key}" role="img" aria-labelledby="c-${key}"></svg></figure>`).join("");
}

function drawCharts() {
  const now = Date.now() / 1000;
  const h = view.history.filter((s) => s.at >= now - 3600);
  view.history = h;
  const x0 = h.length ? Math.max(-60, (h[0].at - now) / 60) : -1;
  for (const [key, label, yf] of CHARTS) {
    lineChart($(`chart-${key}`), [{ points: h.map((s) => [(s.at - now) / 60, s[key]]), cls: "raw" }],
      { xRange: [Math.min(x0, -1), 0], xFormat: (v) => `${x0 > -5 ? v.toFixed(1) : v.toFixed(0)} min`,
        yFormat: yf, title: label });
  }
}

function drawKpis(m) {
  const items = [
    ["completed", m.completed, (v) => v],
    ["queued", m.counts.queued, (v) => v],
    ["per hour (last min)", m.throughput_per_min * 60, (v) => fmt(v, 0)],
    ["mean lead time", m.leadtime_mean, (v) => `${fmt(v, 1)} steps`],
    ["mean delay", m.delay_mean, (v) => `${fmt(v, 1)} steps`],
    ["late rate", m.late_rate, (v) => (v === null ? "—" : `${Math.round(100 * v)}%`)],
    ["normalised distance", m.norm_distance, fmt],
  ];
  $("kpis").innerHTML = items.map(([k, v, f]) =>
    `<div><dt>${k}</dt><dd data-kpi="${k}">${v === null || v === undefined ? "—" : f(v)}</dd></div>`).join("");
}

// ------------------------------------------------------------------ controls

function drawControls(a) {
  const pause = $("pause");
  pause.textContent = a.paused ? "Resume dispatching" : "Pause dispatching";
  pause.setAttribute("aria-pressed", String(a.paused));
  const opts = [["onboard", "on-board (robots bid)"],
    ...(a.dispatchers || []).map((d) => [d, d]),
    ...view.runs.filter((r) => r.has_policy).map((r) => [`policy:${r.name}`, `DQN policy: ${r.name}`])];
  const sel = $("dispatcher");
  setOptions(sel, opts);
  if (document.activeElement !== sel) {
    let cur = a.bidding === "server" ? a.dispatcher : "onboard";
    if (cur.startsWith("policy:")) {
      const run = view.runs.find((r) => cur.endsWith(`/${r.name}`) || cur === `policy:${r.name}`);
      cur = run ? `policy:${run.name}` : cur;
    }
    if (opts.some(([v]) => v === cur)) sel.value = cur;
  }
  const k = $("lookahead");
  if (document.activeElement !== k) k.value = a.lookahead;
  const rule = `${dispatcherSwatch(a.dispatcher)}${esc(a.dispatcher)}`;
  $("auctioneer").innerHTML =
    `${a.paused ? "Paused" : "Dispatching"} · K ${a.lookahead} · N ${a.queue} · ` +
    `bids: ${a.bidding === "server" ? `server (${rule})` : `on board (server rule ${rule})`} · ` +
    `${a.rounds} rounds`;
}

async function control(msgNode, what, fn) {
  try {
    await fn();
    announce(msgNode, what);
  } catch (e) {
    announce(msgNode, `${what} failed: ${e.message}`, false);
  }
}

function wireControls() {
  $("map").addEventListener("click", onMapClick);
  $("map").addEventListener("keydown", onMapKey);
  for (const id of ["sx", "sy", "ex", "ey"]) $(id).addEventListener("input", drawPick);
  $("pause").addEventListener("click", () => {
    const paused = !(view.snap && view.snap.auctioneer.paused);
    control($("control-msg"), paused ? "Dispatching paused" : "Dispatching resumed",
      async () => drawControls(await api("PATCH", "/auctioneer", { paused })));
  });
  $("dispatcher").addEventListener("change", (e) => {
    const v = e.target.value;
    const body = v === "onboard" ? { bidding: "mixed" }
      : v.startsWith("policy:") ? { policy: v.slice(7), bidding: "server" }
      : { dispatcher: v, bidding: "server" };
    control($("control-msg"), `Dispatcher: ${v}`, async () => drawControls(await api("PATCH", "/auctioneer", body)));
  });
  $("apply-k").addEventListener("click", () => {
    const K = parseInt($("lookahead").value, 10);
    control($("control-msg"), `K = ${K}`, async () => drawControls(await api("PATCH", "/auctioneer", { lookahead: K })));
  });
  $("create").addEventListener("submit", (e) => {
    e.preventDefault();
    const body = {
      start: [+$("sx").value, +$("sy").value],
      end: [+$("ex").value, +$("ey").value],
      ability: +$("ability").value,
    };
    const d = $("deadline").value;
    if (d !== "" && view.snap) body.deadline = Math.ceil(view.snap.t + +d);
    const msg = $("create-msg");
    api("POST", "/tasks", body).then((task) => {
      announce(msg, `Task ${task.id} created: [${task.start}] → [${task.end}]`);
      msg.dataset.task = task.id;
      view.pick = "start";
    }).catch((err) => announce(msg, `Task not created: ${err.message}`, false));
  });
  $("queue").addEventListener("change", (e) => {
    if (e.target.name === "qsel") view.selected = e.target.value;
  });
  $("queue").addEventListener("click", (e) => {
    const b = e.target.closest("button.cancel");
    if (!b) return;
    const id = b.dataset.task;
    control($("queue-msg"), `Task ${id} cancelled`, () => api("POST", `/tasks/${encodeURIComponent(id)}/cancel`));
  });
  $("assign").addEventListener("click", () => {
    const id = view.selected, robot = $("assign-robot").value;
    if (!id) { announce($("queue-msg"), "Select a queued task first", false); return; }
    control($("queue-msg"), `Task ${id} assigned to ${robot}`,
      () => api("POST", `/tasks/${encodeURIComponent(id)}/assign`, { robot }));
  });
}

// ------------------------------------------------------------------ live feed

function render(snap) {
  view.snap = snap;
  const parts = [
    ["tasks", () => { if (changed("tasks", snap.tasks)) drawTasks(snap.tasks); }],
    ["robots", () => drawRobots(snap.robots, snap.tasks)],
    ["queue", () => drawQueue(snap)],
    ["robotTable", () => drawRobotTable(snap)],
    ["rounds", () => drawRounds(snap)],
    ["kpis", () => drawKpis(snap.metrics)],
    ["controls", () => drawControls(snap.auctioneer)],
  ];
  for (const [name, fn] of parts) {
    const t0 = performance.now();
    fn();
    stats.parts[name] = (stats.parts[name] || 0) + performance.now() - t0;
  }
  const k = snap.kpi;
  if (k && (!view.history.length || k.at > view.history[view.history.length - 1].at)) {
    view.history.push(k);
    drawCharts();
  }
}

const stats = { renderMs: [], parts: {} };
window.fleetbidStats = stats;

function connect() {
  const src = new EventSource("/api/events");
  src.addEventListener("open", () => announce($("conn"), "live"));
  src.addEventListener("state", (e) => {
    const t0 = performance.now();
    render(JSON.parse(e.data));
    // render times of the last updates (the tests check the page stays smooth at 100 robots)
    stats.renderMs.push(performance.now() - t0);
    if (stats.renderMs.length > 50) stats.renderMs.shift();
    document.body.dataset.updates = String(+(document.body.dataset.updates || 0) + 1);
  });
  src.addEventListener("error", () => announce($("conn"), "reconnecting…", false));
}

async function main() {
  await loadPalette(); // colours first: the map and the rounds draw with them
  view.map = await api("GET", "/map");
  drawGrid();
  setupCharts();
  for (const [id, max] of [["sx", 0], ["ex", 0], ["sy", 1], ["ey", 1]]) $(id).max = view.map.grid[max] - 1;
  wireControls();
  try { view.runs = await api("GET", "/runs"); } catch { view.runs = []; }
  view.history = await api("GET", "/metrics/history");
  drawCharts();
  connect();
}

main().catch((e) => announce($("conn"), e.message, false)); // e.g. 401: the token form is up
