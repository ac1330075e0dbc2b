// With `fleetbid serve --auth tokens` the dashboard needs an API token (docs/service.md,
// "Authentication"). It is kept in localStorage and sent as `Authorization: Bearer` with
// every call; a copy in a SameSite=Strict cookie serves the live feed, since EventSource
// cannot send headers (the server takes the cookie for reads only).
const TOKEN_KEY = "fleetbid_token";

function storedToken() {
  try { return localStorage.getItem(TOKEN_KEY) || ""; } catch { return ""; }
}

function setCookie(value) {
  const secure = location.protocol === "https:" ? "; Secure" : "";
  document.cookie = `${TOKEN_KEY}=${encodeURIComponent(value)}; path=/api; SameSite=Strict${secure}`;
}

if (storedToken()) setCookie(storedToken()); // the cookie ends with the browser session

let asking = false;

// A small sign-in form at the top of the page; the page reloads with the new token.
export function askToken(message) {
  if (asking) return;
  asking = true;
  const form = document.createElement("form");
  form.id = "token-form";
  form.className = "panel wide token";
  form.setAttribute("aria-labelledby", "token-h");
  form.innerHTML = `<h2 id="token-h">API token needed</h2>
    <p id="token-help" class="help">${esc(message)}. Paste a token from
      <code>fleetbid token create --role viewer|operator|admin</code>; this browser keeps it.</p>
    <div class="row">
      <label>Token <input id="token-input" type="password" autocomplete="off" required
        spellcheck="false" aria-describedby="token-help"></label>
      <button type="submit">Use token</button>
    </div>`;
  (document.getElementById("main") || document.body).prepend(form);
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    const value = form.querySelector("#token-input").value.trim();
    if (!value) return;
    try { localStorage.setItem(TOKEN_KEY, value); } catch { /* private mode: cookie only */ }
    setCookie(value);
    location.reload();
  });
  form.querySelector("#token-input").focus();
}

// Calls of the public REST API (the dashboard does nothing the API cannot).
// `X-Fleetbid-Client` marks the call as not CORS-simple: the server refuses a state change
// without it (or a JSON body), so another site's page cannot pause the fleet (docs/service.md).
export async function api(method, path, body) {
  const init = { method, headers: { "X-Fleetbid-Client": "dashboard" } };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const token = storedToken();
  if (token) init.headers["Authorization"] = `Bearer ${token}`;
  const resp = await fetch(`/api${path}`, init);
  const text = await resp.text();
  const data = text ? JSON.parse(text) : null;
  if (!resp.ok) {
    const detail = data && data.detail;
    const msg = Array.isArray(detail)
      ? detail.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ")
      : detail || resp.statusText;
    if (resp.status === 401) askToken(msg);
    throw new Error(msg);
  }
  return data;
}

export function announce(node, text, ok = true) {
  node.textContent = text;
  node.classList.toggle("error", !ok);
}

export function esc(s) {
  return String(s).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
}

export const ABILITY_NAMES = ["ability 0", "ability 1", "ability 2"];

// The one palette of fleetbid (fleetbid/contracts/palette.py), served as
// /dashboard/palette.json so no colour is written twice: ability and task-status colours become
// the CSS variables --ab0… and --queued…, dispatcher colours --d-<name>.
export const palette = { dispatchers: {}, abilities: [], tasks: {}, other: "#56b4e9" };

export async function loadPalette() {
  const resp = await fetch("/dashboard/palette.json");
  if (!resp.ok) return palette;
  Object.assign(palette, await resp.json());
  const root = document.documentElement.style;
  palette.abilities.forEach((c, i) => root.setProperty(`--ab${i}`, c));
  for (const [k, c] of Object.entries(palette.tasks)) root.setProperty(`--${k}`, c);
  for (const [k, c] of Object.entries(palette.dispatchers)) root.setProperty(`--d-${k}`, c);
  return palette;
}

// dispatcher_color of palette.py: dqn / policy:<run> are dqn, offline… is offline.
export function dispatcherColor(name) {
  const base = String(name).trim().toLowerCase();
  if (base.startsWith("dqn") || base.startsWith("policy:")) return palette.dispatchers.dqn || palette.other;
  if (base.startsWith("offline")) return palette.dispatchers.offline || palette.other;
  return palette.dispatchers[base] || palette.other;
}

// A small square in the dispatcher's colour, before its name.
export function dispatcherSwatch(name) {
  return `<span class="sw dsw" style="background:${esc(dispatcherColor(name))}" aria-hidden="true"></span>`;
}
