// Calls of the public REST API (the dashboard does nothing the API cannot).
export async function api(method, path, body) {
  const init = { method, headers: {} };
  if (body !== undefined) {
    init.headers["Content-Type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const resp = await fetch(`/api${path}`, init);
  const text = await resp.text();
  const data = text ? JSON.parse(text) : null;
  if (!resp.ok) {
    const detail = data && data.detail;
    const msg = Array.isArray(detail)
      ? detail.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ")
      : detail || resp.statusText;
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
