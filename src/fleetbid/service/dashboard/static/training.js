// The training view: runs under --runs, their learning curves (EMA-smoothed), and loading a
// run's exported policy into the live fleet (PATCH /api/auctioneer, the public API).
import { api, announce, esc } from "./common.js";
import { ema, fmt, lineChart } from "./charts.js";

const $ = (id) => document.getElementById(id);
const PREFERRED = [
  ["reward", "Reward"], ["delay_mean", "Mean delay [steps]"], ["leadtime_mean", "Mean lead time [steps]"],
  ["norm_distance", "Normalised distance"], ["late_rate", "Late rate"], ["epsilon", "ε (exploration)"],
  ["loss", "Loss"],
];
const state = { runs: [], current: null, curves: null };

function drawRuns() {
  $("runs").tBodies[0].innerHTML = state.runs.map((r) => `
    <tr data-run="${esc(r.name)}" aria-selected="${r.name === state.current}">
      <th scope="row"><button type="button" class="show link" data-run="${esc(r.name)}"
        aria-label="show curves of run ${esc(r.name)}">${esc(r.name)}</button></th>
      <td>${r.episodes}</td><td>${fmt(r.last.reward)}</td><td>${fmt(r.last.delay_mean)}</td>
      <td>${r.has_policy ? "yes" : "—"}</td>
      <td>${r.has_policy ? `<button type="button" class="load" data-run="${esc(r.name)}"
        aria-label="load the policy of run ${esc(r.name)} into the fleet">Load into fleet</button>` : ""}</td>
    </tr>`).join("") || `<tr><td colspan="6" class="empty">no runs (start the server with --runs DIR)</td></tr>`;
}

function drawCurves() {
  const c = state.curves;
  if (!c) return;
  const alpha = +$("alpha").value;
  $("alpha-value").textContent = alpha.toFixed(2);
  const m = c.metrics;
  const x = m.episode || (Object.values(m)[0] || []).map((_, i) => i);
  const keys = PREFERRED.filter(([k]) => k in m);
  for (const k of Object.keys(m)) {
    if (k !== "episode" && !keys.some(([p]) => p === k)) keys.push([k, k]);
  }
  // a run of several seeds (fleetbid train --seeds) shows its lowest seed's seed_S/metrics.csv
  const seeds = (Array.isArray(c.summary.config.seeds) ? c.summary.config.seeds : [])
    .filter(Number.isInteger).sort((a, b) => a - b);
  const seedNote = seeds.length > 1 ? `; seed ${seeds[0]} of seeds ${seeds.join(", ")}` : "";
  $("curves-run").textContent = `Run ${c.summary.name}: ${c.summary.episodes} episodes${seedNote}; ` +
    `columns ${c.summary.columns.join(", ")}`;
  $("curves").innerHTML = keys.map(([k, label]) => `
    <figure><figcaption id="t-${esc(k)}">${esc(label)}</figcaption>
      <svg class="chart" data-col="${esc(k)}" role="img" aria-labelledby="t-${esc(k)}"></svg></figure>`).join("");
  for (const [k, label] of keys) {
    const ys = m[k];
    const sm = ema(ys, alpha);
    lineChart(document.querySelector(`svg[data-col="${CSS.escape(k)}"]`), [
      { points: x.map((xi, i) => [xi, ys[i]]), cls: "faint" },
      { points: x.map((xi, i) => [xi, sm[i]]), cls: "smooth" },
    ], { title: `${label} per episode (EMA α ${alpha})`, xFormat: (v) => fmt(v, 0) });
  }
}

async function show(name) {
  state.current = name;
  drawRuns();
  try {
    state.curves = await api("GET", `/runs/${encodeURIComponent(name)}`);
    drawCurves();
  } catch (e) {
    announce($("run-msg"), `Cannot read run ${name}: ${e.message}`, false);
  }
}

async function load(name) {
  try {
    const a = await api("PATCH", "/auctioneer", { policy: name, bidding: "server" });
    announce($("run-msg"), `Policy of ${name} loaded: the server now bids for every robot (${a.dispatcher})`);
  } catch (e) {
    announce($("run-msg"), `Policy of ${name} not loaded: ${e.message}`, false);
  }
}

async function main() {
  $("runs").addEventListener("click", (e) => {
    const b = e.target.closest("button");
    if (!b) return;
    if (b.classList.contains("load")) load(b.dataset.run);
    else show(b.dataset.run);
  });
  $("alpha").addEventListener("input", drawCurves);
  state.runs = await api("GET", "/runs");
  drawRuns();
  if (state.runs.length) show(state.runs[0].name);
}

main().catch((e) => announce(document.getElementById("run-msg"), e.message, false));
