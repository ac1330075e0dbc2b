// The live fleet view: map, queues, auction rounds, KPIs and the operator's controls.
// State arrives as server-sent events (GET /api/events); every control is a REST call.
import { api, announce, dispatcherSwatch, esc, loadPalette } from "./common.js";
import { el, fmt, lineChart } from "./charts.js";
import { END_KINDS, Floor, KINDS, START_KINDS, drawFloor, kindName, layoutColours, shapePath } from "./layout.js";
import { MapView } from "./mapview.js";

const $ = (id) => document.getElementById(id);
const short = (id) => (id && id.length > 8 ? id.slice(0, 6) : id);

const view = {
  map: null,        // GET /api/map
  floor: null,      // GET /api/layout as a Floor (layout.js); null on the report's grid
  layoutKey: "",    // "map_id version" of the layout drawn
  mv: null,         // zoom and pan (mapview.js)
  last: new Map(),  // robot id -> where its marker was last put (on a floor)
  routes: new Map(), // robot id -> its cached route on a floor
  snap: null,       // the last snapshot
  history: [],      // KPI samples of the last hour
  robots: new Map(), // id -> <g> marker
  pick: "start",    // which end a map click sets next
  sig: {},          // signatures of rendered tables (re-render only on change)
  runs: [],
};

// ------------------------------------------------------------------ map

// On the report's grid (GET /api/layout says grid:WxH) the map is W × H cells as it always
// was; on a floor layout (SPEC §10) it is the layout's graph (layout.js), in metres.
function Y(y) { return view.map.grid[1] - 1 - y; }

function mapLayers(svg) {
  el("g", { id: "layer-tasks" }, svg);
  el("g", { id: "layer-routes" }, svg);
  el("g", { id: "layer-robots" }, svg);
  el("g", { id: "layer-pick" }, svg);
  view.robots.clear();
  view.last.clear();
}

function drawGrid() {
  const [W, H] = view.map.grid;
  const svg = $("map");
  svg.setAttribute("viewBox", `-0.6 -0.6 ${W + 0.2} ${H + 0.2}`);
  svg.replaceChildren();
  svg.classList.remove("floor-map");
  svg.style.aspectRatio = "";
  $("cell-ends").hidden = $("cell-ends").disabled = false;
  $("floor-ends").hidden = $("floor-ends").disabled = true;
  document.querySelectorAll(".floor-legend").forEach((n) => n.remove());
  $("robots").tHead.rows[0].cells[4].textContent = "cell";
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
  mapLayers(svg);
  view.mv.labelScale = Infinity;
  view.mv.fit({ x: -0.6, y: -0.6, w: W + 0.2, h: H + 0.2 });
}

function drawFloorMap() {
  const f = view.floor;
  const svg = $("map");
  svg.replaceChildren();
  svg.classList.add("floor-map");
  drawFloor(f, svg);
  mapLayers(svg);
  const pad = 1.2 * f.unit;
  const box = { x: f.box.x0 - pad, y: -f.box.y1 - pad, w: f.box.x1 - f.box.x0 + 2 * pad, h: f.box.y1 - f.box.y0 + 2 * pad };
  svg.style.aspectRatio = `${Math.max(0.6, Math.min(2.2, box.w / box.h)).toFixed(3)}`;
  // station names show once a station mark is big enough to read them
  view.mv.labelScale = Math.max(1, 26 / Math.max(box.w, box.h) * Math.sqrt(f.stations.length) / 3);
  view.mv.fit(box);
  svg.dataset.nodes = String(f.nodes.length);
  svg.dataset.edges = String(f.edges.length);
  svg.dataset.stations = String(f.stations.length);
  floorForm();
}

// the form and the texts of a floor: stations instead of cells
function floorForm() {
  const f = view.floor;
  $("cell-ends").hidden = $("cell-ends").disabled = true;
  $("floor-ends").hidden = $("floor-ends").disabled = false;
  const opts = (kinds) => f.stations.filter((n) => kinds.has(n.station.kind))
    .sort((a, b) => a.station.name.localeCompare(b.station.name, undefined, { numeric: true }))
    .map((n) => new Option(`${n.station.name} (${kindName(n.station.kind)})`, n.id));
  $("s-node").replaceChildren(new Option("—", ""), ...opts(START_KINDS));
  $("e-node").replaceChildren(new Option("—", ""), ...opts(END_KINDS));
  $("map-desc").textContent = `Floor ${f.name}: lanes between nodes (arrows: one-way), stations ` +
    "by kind. Robots are circles coloured by ability with a battery bar; a dashed line is the " +
    "route of the tasks a robot holds, along the lanes. Tasks: ring = start, square = end. " +
    "Click near a station to set a new task's start (a pickup station), then its end (a drop " +
    "station); or, with the map focused, move between stations with the arrow keys and press " +
    "Enter. Zoom with the wheel, the buttons or + and −, drag to pan.";
  $("robots").tHead.rows[0].cells[4].textContent = "node";
  const legend = document.querySelector(".legend");
  legend.querySelectorAll(".floor-legend").forEach((n) => n.remove());
  const kinds = new Set(f.stations.map((n) => n.station.kind));
  for (const k of KINDS.filter((x) => kinds.has(x))) {
    const li = document.createElement("li");
    li.className = "floor-legend";
    li.innerHTML = `<svg class="lsw" viewBox="-1.3 -1.3 2.6 2.6" aria-hidden="true"><path class="stn stn-${k}" d="${shapePath(k, 0, 0, 1)}"/></svg>${esc(kindName(k))}`;
    legend.append(li);
  }
  const li = document.createElement("li");
  li.className = "floor-legend";
  li.innerHTML = '<span class="lane-sw" aria-hidden="true">→</span>one-way lane';
  legend.append(li);
}

async function loadMap() {
  view.map = await api("GET", "/map");
  let body = null;
  try { body = await api("GET", "/layout"); } catch { body = null; } // an older server: the grid
  setFloor(body);
}

function setFloor(body) {
  view.layoutKey = body ? `${body.map_id} ${body.version}` : "";
  if (body && !body.grid && body.layout && body.layout.nodes.length) {
    view.floor = new Floor(body);
    if (view.snap) view.floor.setStep(view.snap.metrics.step_s);
    drawFloorMap();
  } else {
    view.floor = null;
    drawGrid();
  }
  view.sig = {};
  window.fleetbidMap = { floor: view.floor, view: view.mv };
}

// a new layout version (the feed's layout_version where it has one, else checked whenever
// the live stream reconnects): draw the new floor
async function checkLayout(version) {
  if (version !== undefined && version !== null && view.floor && version === view.floor.version) return;
  let body;
  try { body = await api("GET", "/layout"); } catch { return; }
  if (`${body.map_id} ${body.version}` !== view.layoutKey) setFloor(body);
}

// where a point of the floor or a cell is drawn
function floorXY(n) { return [n.x, -n.y]; }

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
  if (view.floor) {
    const u = view.floor.unit;
    for (const [end, id] of [["start", "s-node"], ["end", "e-node"]]) {
      const n = view.floor.byId.get($(id).value);
      if (!n) continue;
      const [x, y] = floorXY(n);
      el("circle", { cx: x, cy: y, r: 0.48 * u, style: `stroke-width:${+(0.07 * u).toFixed(3)}`, class: `pick pick-${end}`, "data-node": n.id }, layer);
    }
    return;
  }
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

const pickKinds = () => (view.pick === "start" ? START_KINDS : END_KINDS);

function pickStation(n) {
  $(view.pick === "start" ? "s-node" : "e-node").value = n.id;
  announce($("create-msg"), `${view.pick} set to ${n.station.name} (${kindName(n.station.kind)})` +
    (view.pick === "start" ? "; click the end station" : "; choose ability and deadline, then Create task"));
  view.pick = view.pick === "start" ? "end" : "start";
  drawPick();
}

function onMapClick(evt) {
  if (view.mv.wasDrag()) return;
  if (view.floor) {
    const [x, y] = view.mv.toSvg(evt.clientX, evt.clientY);
    const kinds = pickKinds();
    const n = view.floor.nearest(x, -y, (m) => m.station && kinds.has(m.station.kind));
    if (n) pickStation(n);
    return;
  }
  const cell = cellOf(evt);
  if (cell) pickCell(cell);
}

// Keyboard: arrows move a cursor over the cells (on a floor: to the next station that way),
// Enter or Space picks what is under it; + − 0 zoom.
function onMapKey(evt) {
  if (view.mv.onKey(evt)) { evt.preventDefault(); return; }
  if (view.floor) { onFloorKey(evt); return; }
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

function onFloorKey(evt) {
  const f = view.floor;
  const moves = { ArrowLeft: [-1, 0], ArrowRight: [1, 0], ArrowUp: [0, 1], ArrowDown: [0, -1] };
  const kinds = pickKinds();
  const ok = (m) => m.station && kinds.has(m.station.kind);
  let c = view.fcursor && f.byId.get(view.fcursor);
  if (evt.key in moves) {
    const [dx, dy] = moves[evt.key];
    if (!c) {
      c = f.nearest(f.box.x0, f.box.y0, ok);
    } else {
      // the nearest station in a 90° cone that way
      let best = null, bd = Infinity;
      for (const m of f.stations) {
        if (m === c || !ok(m)) continue;
        const vx = m.x - c.x, vy = m.y - c.y, along = vx * dx + vy * dy;
        if (along <= 1e-9 || Math.abs(vx * dy - vy * dx) > along) continue;
        const d = vx * vx + vy * vy;
        if (d < bd) { bd = d; best = m; }
      }
      if (best) c = best;
    }
    if (!c) return;
    view.fcursor = c.id;
    announce($("create-msg"), `${c.station.name} (${kindName(c.station.kind)}): Enter sets the task's ${view.pick}`);
  } else if (evt.key === "Enter" || evt.key === " ") {
    if (!c || !ok(c)) { announce($("create-msg"), `move to a station with the arrow keys first`, false); evt.preventDefault(); return; }
    pickStation(c);
  } else {
    return;
  }
  evt.preventDefault();
  drawCursor();
}

function drawCursor() {
  let r = document.getElementById("map-cursor");
  if (view.floor) {
    const n = view.fcursor && view.floor.byId.get(view.fcursor);
    if (!n) return;
    const u = view.floor.unit;
    if (!r) r = el("circle", { id: "map-cursor", class: "cursor" }, $("layer-pick").parentNode);
    const [x, y] = floorXY(n);
    r.setAttribute("cx", x); r.setAttribute("cy", y);
    r.setAttribute("r", 0.6 * u); r.style.strokeWidth = String(0.1 * u);
    return;
  }
  if (!view.cursor) return;
  if (!r) r = el("rect", { id: "map-cursor", width: 1, height: 1, class: "cursor" }, $("layer-pick").parentNode);
  r.setAttribute("x", view.cursor[0] - 0.5);
  r.setAttribute("y", Y(view.cursor[1]) - 0.5);
}

// ---- tasks on a floor: their start and end nodes. The live feed's tasks carry cells; the
// nodes come from GET /api/tasks (once per task, cached), the nearest station meanwhile.
const taskNodes = new Map(); // task id -> [start node id, end node id]
const wanted = new Set();
let fetching = 0;

function fetchTaskNodes() {
  while (fetching < 4 && wanted.size) {
    const id = wanted.values().next().value;
    wanted.delete(id);
    fetching++;
    api("GET", `/tasks/${encodeURIComponent(id)}`).then((t) => {
      if (t.start_node && t.end_node) { taskNodes.set(id, [t.start_node, t.end_node]); view.tasksDirty = true; }
    }).catch(() => taskNodes.set(id, null)).finally(() => { fetching--; fetchTaskNodes(); });
  }
}

async function loadTaskNodes() {
  // the open tasks at once (three calls rather than one per task)
  await Promise.all(["queued", "assigned", "picked_up"].map((s) =>
    api("GET", `/tasks?status=${s}&limit=2000`).then((ts) => {
      for (const t of ts) if (t.start_node && t.end_node) taskNodes.set(t.id, [t.start_node, t.end_node]);
    }).catch(() => {})));
}

function nodesOf(t) {
  const f = view.floor;
  let ids = t.start_node && t.end_node ? [t.start_node, t.end_node] : taskNodes.get(t.id);
  if (ids === undefined) { wanted.add(t.id); fetchTaskNodes(); }
  let s = ids && f.byId.get(ids[0]), e = ids && f.byId.get(ids[1]);
  // meanwhile the station nearest to the task's (rounded) start and end
  if (!s) s = f.nearest(t.start[0], t.start[1], (n) => n.station && START_KINDS.has(n.station.kind)) || f.nearest(t.start[0], t.start[1]);
  if (!e) e = f.nearest(t.end[0], t.end[1], (n) => n.station && END_KINDS.has(n.station.kind)) || f.nearest(t.end[0], t.end[1]);
  return [s, e];
}

function place(n) { return n.station ? n.station.name : n.id; }

function taskText(t) {
  if (!view.floor) return `[${t.start}] → [${t.end}]`;
  const [s, e] = nodesOf(t);
  return `${place(s)} → ${place(e)}`;
}

const pathD = (nodes) => nodes.map((n, i) => `${i ? "L" : "M"}${+n.x.toFixed(3)},${+(-n.y).toFixed(3)}`).join("");

function drawTasks(tasks) {
  const layer = $("layer-tasks");
  layer.replaceChildren();
  const f = view.floor;
  const u = f ? f.unit : 1;
  for (const t of tasks) {
    const g = el("g", { class: `task st-${t.status}`, "data-task": t.id }, layer);
    el("title", {}, g).textContent =
      `task ${t.id}: ${t.status}, ${taskText(t)}, ability ${t.ability}` +
      (t.robot ? `, robot ${t.robot}` : "");
    if (f) {
      const [s, e] = nodesOf(t);
      g.dataset.start = s.id; g.dataset.end = e.id;
      if (t.id === view.selected && t.status === "queued") {
        // the selected task's route along the lanes, start to end
        const path = f.route(s.i, e.i);
        if (path) el("path", { d: pathD(path.map((i) => f.nodes[i])), class: "task-route", style: `stroke-width:${+(0.1 * u).toFixed(3)}`, "data-task-route": t.id }, g);
      }
      const [sx, sy] = floorXY(s), [ex, ey] = floorXY(e);
      el("circle", { cx: sx, cy: sy, r: 0.3 * u, style: `stroke-width:${+(0.09 * u).toFixed(3)}`, class: "task-start" }, g);
      el("rect", { x: ex - 0.22 * u, y: ey - 0.22 * u, width: 0.44 * u, height: 0.44 * u, class: "task-end" }, g);
      continue;
    }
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

// robot markers on a floor: a little larger than a node spacing, so they read at full view
const robotScale = (f) => 1.4 * f.unit;

// a robot on a floor: its metric x/y (the service's), the node ahead of it and behind it
function floorState(r) {
  const f = view.floor;
  const x = r.position[0], y = -r.position[1];
  const behind = f.byId.get(r.edge ? r.edge[0] : r.node);
  const ahead = f.byId.get(r.edge ? r.edge[1] : r.node);
  return { x, y, behind, ahead, edge: r.edge ? r.edge.join(" ") : null };
}

// between two reports a marker drives along the lanes: from where it was, through the nodes
// it passed, to where it is (at most a few nodes; a longer jump is drawn straight)
function moveOnFloor(g, prev, cur) {
  const f = view.floor;
  const pts = [[prev.x, prev.y]];
  let via = null;
  if ((prev.edge === null || prev.edge !== cur.edge) && prev.ahead && cur.behind) {
    via = f.route(prev.ahead.i, cur.behind.i);
    if (via && via.length > 8) via = null;
  }
  for (const i of via || []) pts.push(floorXY(f.nodes[i]));
  g.dataset.via = (via || []).map((i) => f.nodes[i].id).join(" ");
  pts.push([cur.x, cur.y]);
  const seg = pts.slice(1).map((p, i) => Math.hypot(p[0] - pts[i][0], p[1] - pts[i][1]));
  const total = seg.reduce((a, b) => a + b, 0);
  if (total < 1e-6) return;
  const s = robotScale(f);
  let acc = 0;
  const frames = pts.map((p, i) => {
    if (i) acc += seg[i - 1];
    return { transform: `translate(${p[0]}px, ${p[1]}px) scale(${s})`, offset: acc / total };
  });
  if (g._anim) g._anim.cancel();
  g._anim = g.animate(frames, { duration: 480, easing: "linear" });
}

function drawRobots(robots, tasks) {
  const layer = $("layer-robots");
  const routes = $("layer-routes");
  const f = view.floor;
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
    let x, y, cur = null;
    if (f) {
      cur = floorState(r);
      ({ x, y } = cur);
      const prev = view.last.get(r.id);
      if (prev && (prev.x !== x || prev.y !== y)) moveOnFloor(g, prev, cur);
      view.last.set(r.id, cur);
      g.style.transform = `translate(${x}px, ${y}px) scale(${robotScale(f)})`;
      g.setAttribute("data-x", r.position[0].toFixed(2));
      g.setAttribute("data-y", r.position[1].toFixed(2));
      if (r.node) g.setAttribute("data-node", r.node);
    } else {
      x = r.position[0] / cs; y = Y(r.position[1] / cs);
      g.style.transform = `translate(${x}px, ${y}px)`;
      g.setAttribute("data-x", x.toFixed(2));
      g.setAttribute("data-y", y.toFixed(2));
    }
    const held = r.held.map((id) => byId.get(id)).filter(Boolean);
    // the rest of the marker only where it changed (200 robots: most of them do not)
    const bat = (0.6 * Math.max(0, Math.min(1, r.battery))).toFixed(3);
    const sig = `${r.ability} ${r.status} ${bat} ${r.node} ${r.edge} ${held.map((h) => h.id + h.status)}`;
    if (g._sig !== sig) {
      g._sig = sig;
      g.setAttribute("class", `robot ab${r.ability} rs-${r.status}`);
      g.querySelector(".bat").setAttribute("width", bat);
      g.querySelector("text").textContent = markerLabel(r.id);
      g.querySelector("title").textContent =
        `${r.id}: ${r.status}, ability ${r.ability}, battery ${Math.round(100 * r.battery)}%` +
        (f && r.node ? `, at ${r.edge ? `${r.edge[0]} → ${r.edge[1]}` : r.node}` : "") +
        (held.length ? `, route ${f ? taskText(held[0]) : `[${held[0].start}] → [${held[0].end}]`}` : "");
    }
    if (held.length && f) {
      const d = floorRoute(r, cur, held);
      if (d) el("path", { d, class: `route ab${r.ability}`, style: `stroke-width:${+(0.09 * f.unit).toFixed(3)}`, "data-route": r.id }, routes);
    } else if (held.length) {
      const h = held[0];
      let d = `M${x},${y}`;
      if (h.status !== "picked_up") d += `L${h.start[0]},${Y(h.start[1])}`;
      d += `L${h.end[0]},${Y(h.end[1])}`;
      for (const n of held.slice(1)) d += `L${n.start[0]},${Y(n.start[1])}L${n.end[0]},${Y(n.end[1])}`;
      el("path", { d, class: `route ab${r.ability}`, "data-route": r.id }, routes);
    }
  }
  for (const [id, g] of view.robots) {
    if (!seen.has(id)) { g.remove(); view.robots.delete(id); view.last.delete(id); view.routes.delete(id); }
  }
}

// a robot's route on a floor: from the robot to the node ahead, then the quickest route
// through the starts and ends of the tasks it holds (the path is cached while they stay)
function floorRoute(r, cur, held) {
  const f = view.floor;
  if (!cur.ahead) return null;
  const stops = [cur.ahead.i];
  for (const [k, h] of held.entries()) {
    const [s, e] = nodesOf(h);
    if (!(k === 0 && h.status === "picked_up")) stops.push(s.i);
    stops.push(e.i);
  }
  const key = stops.join(" ");
  let c = view.routes.get(r.id);
  if (!c || c.key !== key) {
    const path = f.routeVia(stops);
    c = { key, tail: path.map((i) => { const n = f.nodes[i]; return `L${+n.x.toFixed(3)},${+(-n.y).toFixed(3)}`; }).join("") };
    view.routes.set(r.id, c);
  }
  return `M${+cur.x.toFixed(3)},${+cur.y.toFixed(3)}${c.tail}`;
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
  if (!changed("queue", [queued.map((t) => [t.id, view.floor ? taskText(t) : 0]), K])) return;
  const body = $("queue").tBodies[0];
  body.innerHTML = queued.map((t, i) => `
    <tr class="${i < K ? "lookahead" : ""}" data-task="${esc(t.id)}">
      <td>${i + 1}${i < K ? ' <span class="tag" title="in the look-ahead window">K</span>' : ""}</td>
      <td><label><input type="radio" name="qsel" value="${esc(t.id)}"
        aria-label="select task ${esc(t.id)}"> <code title="${esc(t.id)}">${esc(short(t.id))}</code></label></td>
      <td>${esc(taskText(t))}</td><td>${t.ability}</td><td>${fmt(t.deadline, 0)}</td>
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
  tr.querySelector(".cell").textContent = view.floor ? (r.edge ? `${r.edge[0]} → ${r.edge[1]}` : r.node || "—") : `[${r.cell}]`;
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
    const sig = JSON.stringify([r.status, r.paused, Math.round(r.battery * 100), r.cell, r.node, r.edge, r.held]);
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
  for (const id of ["s-node", "e-node"]) $(id).addEventListener("change", drawPick);
  $("zoom-in").addEventListener("click", () => view.mv.zoomCentre(1.5));
  $("zoom-out").addEventListener("click", () => view.mv.zoomCentre(1 / 1.5));
  $("zoom-fit").addEventListener("click", () => view.mv.reset());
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
    const body = view.floor
      ? { start: $("s-node").value, end: $("e-node").value, ability: +$("ability").value }
      : { start: [+$("sx").value, +$("sy").value], end: [+$("ex").value, +$("ey").value], ability: +$("ability").value };
    const d = $("deadline").value;
    if (d !== "" && view.snap) body.deadline = Math.ceil(view.snap.t + +d);
    const msg = $("create-msg");
    api("POST", "/tasks", body).then((task) => {
      if (task.start_node) taskNodes.set(task.id, [task.start_node, task.end_node]);
      announce(msg, `Task ${task.id} created: ${view.floor ? `${task.start_station || task.start_node} → ${task.end_station || task.end_node}` : `[${task.start}] → [${task.end}]`}`);
      msg.dataset.task = task.id;
      view.pick = "start";
    }).catch((err) => announce(msg, `Task not created: ${err.message}`, false));
  });
  $("queue").addEventListener("change", (e) => {
    if (e.target.name !== "qsel") return;
    view.selected = e.target.value;
    if (view.floor && view.snap) drawTasks(view.snap.tasks); // its route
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
  if (snap.layout_version !== undefined && view.floor && snap.layout_version !== view.floor.version) checkLayout(snap.layout_version);
  if (view.floor) view.floor.setStep(snap.metrics && snap.metrics.step_s);
  const parts = [
    ["tasks", () => {
      if (changed("tasks", [snap.tasks, view.selected]) || view.tasksDirty) drawTasks(snap.tasks);
      view.tasksDirty = false;
    }],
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
  let opened = false;
  src.addEventListener("open", () => {
    announce($("conn"), "live");
    if (opened) checkLayout(); // the server may be another one now, on another layout
    opened = true;
  });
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
  layoutColours();
  view.mv = new MapView($("map"));
  await loadMap();
  if (view.floor) await loadTaskNodes();
  setupCharts();
  for (const [id, max] of [["sx", 0], ["ex", 0], ["sy", 1], ["ey", 1]]) $(id).max = view.map.grid[max] - 1;
  wireControls();
  try { view.runs = await api("GET", "/runs"); } catch { view.runs = []; }
  view.history = await api("GET", "/metrics/history");
  drawCharts();
  connect();
}

main().catch((e) => announce($("conn"), e.message, false)); // e.g. 401: the token form is up
