// The floor layout (SPEC §10) on the dashboard's map: the graph of GET /api/layout, its
// quickest routes (the service's rule: edge steps and tie rule of core/layout/model.py's
// Layout.route) and the static drawing — lanes, arrows on one-way lanes, nodes, stations by
// kind — made once per layout version, so zooming, panning and moving robots never touch it.
import { el } from "./charts.js";
import { palette } from "./common.js";

export const KINDS = ["pickup", "drop", "both", "charger", "park"];
export const START_KINDS = new Set(["pickup", "both"]);
export const END_KINDS = new Set(["drop", "both"]);
const KIND_NAMES = { pickup: "pickup", drop: "drop", both: "pickup + drop", charger: "charger", park: "park" };
const UNREACHABLE = Infinity;

// Station and lane colours come from palette.json (contracts/palette.py STATION_COLORS,
// LAYOUT_COLORS) as CSS variables --stn-<kind> and --lay-<part>.
export function layoutColours() {
  const root = document.documentElement.style;
  for (const k of KINDS) root.setProperty(`--stn-${k}`, (palette.stations || {})[k] || palette.other);
  for (const [k, c] of Object.entries(palette.layout || {})) root.setProperty(`--lay-${k.replace(/_/g, "-")}`, c);
}

export function kindName(kind) { return KIND_NAMES[kind] || kind; }

// A small binary heap of [key, value] (Dijkstra's queue).
class Heap {
  constructor() { this.a = []; }
  get size() { return this.a.length; }
  push(k, v) {
    const a = this.a; a.push([k, v]);
    let i = a.length - 1;
    while (i > 0) {
      const p = (i - 1) >> 1;
      if (a[p][0] <= a[i][0]) break;
      [a[p], a[i]] = [a[i], a[p]]; i = p;
    }
  }
  pop() {
    const a = this.a, top = a[0], last = a.pop();
    if (a.length) {
      a[0] = last;
      let i = 0;
      for (;;) {
        const l = 2 * i + 1, r = l + 1;
        let m = i;
        if (l < a.length && a[l][0] < a[m][0]) m = l;
        if (r < a.length && a[r][0] < a[m][0]) m = r;
        if (m === i) break;
        [a[m], a[i]] = [a[i], a[m]]; i = m;
      }
    }
    return top;
  }
}

export class Floor {
  // body: GET /api/layout
  constructor(body) {
    const L = body.layout;
    this.mapId = body.map_id;
    this.version = body.version;
    this.name = L.name || body.map_id;
    this.nodes = L.nodes.map((n, i) => ({ id: n.id, x: n.x, y: n.y, station: n.station || null, i }));
    this.byId = new Map(this.nodes.map((n) => [n.id, n]));
    this.edges = [];
    for (const e of L.edges) {
      const a = this.byId.get(e.from), b = this.byId.get(e.to);
      if (!a || !b) continue;
      const length = e.length ?? Math.hypot(b.x - a.x, b.y - a.y);
      const max = e.max_speed ?? null;
      this.edges.push({ a: a.i, b: b.i, length, max });
      if (e.two_way) this.edges.push({ a: b.i, b: a.i, length, max });
    }
    this.out = this.nodes.map(() => []);
    this.inn = this.nodes.map(() => []);
    this.edges.forEach((e, k) => { this.out[e.a].push(k); this.inn[e.b].push(k); });
    // lanes: a pair of opposite edges is one two-way lane, any other edge a one-way lane
    const key = (a, b) => `${a} ${b}`;
    const seen = new Map();
    this.edges.forEach((e, k) => { if (!seen.has(key(e.a, e.b))) seen.set(key(e.a, e.b), k); });
    this.lanes = [];
    const done = new Set();
    this.edges.forEach((e, k) => {
      if (done.has(key(e.a, e.b))) return;
      done.add(key(e.a, e.b));
      const back = seen.get(key(e.b, e.a));
      const twoWay = back !== undefined;
      if (twoWay) done.add(key(e.b, e.a));
      const slow = e.max !== null && e.max < 1;
      this.lanes.push({ a: e.a, b: e.b, twoWay, slow, edges: twoWay ? 2 : 1 });
    });
    this.stations = this.nodes.filter((n) => n.station);
    const xs = this.nodes.map((n) => n.x), ys = this.nodes.map((n) => n.y);
    this.box = { x0: Math.min(...xs), x1: Math.max(...xs), y0: Math.min(...ys), y1: Math.max(...ys) };
    const lengths = this.edges.map((e) => e.length).filter((l) => l > 0).sort((a, b) => a - b);
    // the size of a marker: the typical node spacing (1 m on grids, 1-1.5 m on the warehouse)
    this.unit = Math.max(0.4, Math.min(3, lengths.length ? lengths[lengths.length >> 1] : 1));
    this.stepS = null;
    this.toTarget = new Map(); // target node -> steps from every node (cached)
  }

  // SVG coordinates: x east, y north drawn upwards
  sx(x) { return x; }
  sy(y) { return -y; }

  // the service clock's step [s] (GET /api/metrics step_s): a step is the time for 1 m at the
  // robots' speed v = 1 / step_s, so an edge takes max(1, round(length / min(1, max_speed step_s)))
  setStep(stepS) {
    if (!(stepS > 0) || stepS === this.stepS) return;
    this.stepS = stepS;
    this.steps = this.edges.map((e) => {
      const f = e.max === null ? 1 : Math.min(1, e.max * stepS);
      return Math.max(1, Math.floor(e.length / f + 0.5));
    });
    this.toTarget.clear();
  }

  edgeCost(k) { return this.steps ? this.steps[k] : this.edges[k].length; }

  // steps from every node to node b (Dijkstra on the reversed graph), cached per target
  distTo(b) {
    let d = this.toTarget.get(b);
    if (d) return d;
    d = new Float64Array(this.nodes.length).fill(UNREACHABLE);
    d[b] = 0;
    const h = new Heap();
    h.push(0, b);
    while (h.size) {
      const [du, u] = h.pop();
      if (du > d[u]) continue;
      for (const k of this.inn[u]) {
        const v = this.edges[k].a, nd = du + this.edgeCost(k);
        if (nd < d[v]) { d[v] = nd; h.push(nd, v); }
      }
    }
    if (this.toTarget.size > 400) this.toTarget.delete(this.toTarget.keys().next().value);
    this.toTarget.set(b, d);
    return d;
  }

  // Layout.route's rule: from each node take the first out-edge, in the layout's edge order,
  // that starts a quickest route to b. Node indices from a to b inclusive; null: unreachable.
  route(a, b) {
    if (a === b) return [a];
    const d = this.distTo(b);
    if (d[a] === UNREACHABLE) return null;
    const eps = this.steps ? 0 : 1e-9;
    const path = [a];
    let u = a;
    while (u !== b && path.length <= this.nodes.length) {
      let next = -1;
      for (const k of this.out[u]) {
        const v = this.edges[k].b;
        if (Math.abs(this.edgeCost(k) + d[v] - d[u]) <= eps) { next = v; break; }
      }
      if (next < 0) return null;
      path.push(next); u = next;
    }
    return path;
  }

  // a route through several nodes in turn (consecutive duplicates dropped)
  routeVia(points) {
    const out = [];
    for (let i = 0; i < points.length; i++) {
      if (i === 0) { out.push(points[0]); continue; }
      const leg = this.route(points[i - 1], points[i]);
      if (!leg) return out;
      out.push(...leg.slice(1));
    }
    return out;
  }

  nearest(x, y, filter = null) {
    let best = null, bd = Infinity;
    for (const n of this.nodes) {
      if (filter && !filter(n)) continue;
      const d = (n.x - x) ** 2 + (n.y - y) ** 2;
      if (d < bd) { bd = d; best = n; }
    }
    return best;
  }
}

// station marks: a shape per kind (as `fleetbid render` draws them), centred on 0, radius ~1
const SHAPES = {
  pickup: poly(5, 1, -Math.PI / 2),
  drop: star(),
  both: [[0, -1.15], [1.15, 0], [0, 1.15], [-1.15, 0]],
  charger: [[-0.35, -1], [0.35, -1], [0.35, -0.35], [1, -0.35], [1, 0.35], [0.35, 0.35], [0.35, 1],
    [-0.35, 1], [-0.35, 0.35], [-1, 0.35], [-1, -0.35], [-0.35, -0.35]],
  park: poly(6, 1, 0),
};

function poly(n, r, a0) {
  return Array.from({ length: n }, (_, i) => [r * Math.cos(a0 + (2 * Math.PI * i) / n), r * Math.sin(a0 + (2 * Math.PI * i) / n)]);
}

function star() {
  return Array.from({ length: 10 }, (_, i) => {
    const r = i % 2 ? 0.5 : 1.2, a = -Math.PI / 2 + (Math.PI * i) / 5;
    return [r * Math.cos(a), r * Math.sin(a)];
  });
}

export function shapePath(kind, x, y, r) {
  const pts = SHAPES[kind] || SHAPES.pickup;
  return "M" + pts.map(([px, py]) => `${(x + r * px).toFixed(3)},${(y + r * py).toFixed(3)}`).join("L") + "Z";
}

const f3 = (v) => +v.toFixed(3);

// The static floor, drawn once into `parent` (a <g>): lanes, nodes, stations and their labels.
export function drawFloor(floor, parent) {
  const u = floor.unit;
  const defs = el("defs", {}, parent);
  const m = el("marker", {
    id: "lane-arrow", viewBox: "0 0 10 10", refX: 5, refY: 5, markerWidth: 4.5, markerHeight: 4.5,
    orient: "auto", markerUnits: "strokeWidth",
  }, defs);
  el("path", { d: "M0,1 L10,5 L0,9 Z", class: "lane-arrow" }, m);
  const g = el("g", { class: "floor", "data-map-id": floor.mapId, "data-version": String(floor.version) }, parent);
  g.style.setProperty("--u", String(u));
  const lanes = el("g", { class: "lanes", "stroke-width": f3(0.07 * u) }, g);
  for (const lane of floor.lanes) {
    const a = floor.nodes[lane.a], b = floor.nodes[lane.b];
    const x1 = f3(a.x), y1 = f3(-a.y), x2 = f3(b.x), y2 = f3(-b.y);
    const cls = `lane ${lane.twoWay ? "two-way" : "one-way"}${lane.slow ? " slow" : ""}`;
    const attrs = { class: cls, "data-from": a.id, "data-to": b.id, "data-edges": lane.edges };
    if (lane.twoWay) {
      el("line", { ...attrs, x1, y1, x2, y2 }, lanes);
    } else {
      // the arrow sits on the middle vertex, pointing from `from` to `to`
      const mx = f3((a.x + b.x) / 2), my = f3(-(a.y + b.y) / 2);
      el("path", { ...attrs, d: `M${x1},${y1}L${mx},${my}L${x2},${y2}`, "marker-mid": "url(#lane-arrow)" }, lanes);
    }
  }
  const nodes = el("g", { class: "nodes" }, g);
  const r = f3(0.08 * u);
  for (const n of floor.nodes) {
    el("circle", { cx: f3(n.x), cy: f3(-n.y), r, "data-node": n.id }, nodes);
  }
  const st = el("g", { class: "stations" }, g);
  const labels = el("g", { class: "station-labels" }, g);
  for (const n of floor.stations) {
    const { name, kind } = n.station;
    const p = el("path", {
      d: shapePath(kind, n.x, -n.y, 0.26 * u), class: `stn stn-${kind}`, "data-node": n.id,
      "data-station": name, "data-kind": kind,
    }, st);
    el("title", {}, p).textContent = `${name} (${kindName(kind)}), node ${n.id}`;
    const t = el("text", { x: f3(n.x), y: f3(-n.y - 0.42 * u), "text-anchor": "middle", "font-size": f3(0.28 * u) }, labels);
    t.textContent = name;
  }
  return g;
}
