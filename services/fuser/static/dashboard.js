"use strict";
// Live dashboard: polls the fuser's REST API; no build step, no external resources.
const $ = (id) => document.getElementById(id);
const RANGES = { t_: [0, 1], slope_deg: [0, 45], step_m: [0, 0.3], roughness_m: [0, 0.1] };
let formFilled = false;

function rangeOf(layer) {
  if (layer.startsWith("t_")) return RANGES.t_;
  return RANGES[layer] || null;
}

function refreshMap() {
  const layer = $("layer").value;
  fetch(`maps/fused?format=png&layers=${layer}`, { cache: "no-store" })
    .then((res) => (res.ok ? res.blob() : null))
    .then((blob) => {
      if (!blob) return;
      const old = $("map").src;
      $("map").src = URL.createObjectURL(blob);
      if (old.startsWith("blob:")) URL.revokeObjectURL(old);
    }).catch(() => {});
  const r = rangeOf(layer);
  $("bar").className = "bar " + (layer.startsWith("t_") ? "scores" : "viridis");
  $("lo").textContent = r ? r[0] : "min";
  $("hi").textContent = r ? r[1] : "max";
  fetch("maps/fused/meta", { cache: "no-store" }).then((res) => res.ok ? res.json() : null).then((m) => {
    if (!m) return;
    $("seq").textContent = m.seq;
    // top view: row = -x, column = -y (see common/gridmap.render_png)
    const [nx, ny] = m.shape;
    const ix = (m.robot_xy[0] - m.origin[0]) / m.resolution;
    const iy = (m.robot_xy[1] - m.origin[1]) / m.resolution;
    const dot = $("robot");
    dot.style.top = `${100 * (nx - 1 - ix + 0.5) / nx}%`;
    dot.style.left = `${100 * (ny - 1 - iy + 0.5) / ny}%`;
    dot.style.display = "block";
  }).catch(() => {});
}

function cell(text, cls) {
  const td = document.createElement("td");
  td.textContent = text;
  if (cls) td.className = cls;
  return td;
}

function refreshHealth() {
  fetch("health", { cache: "no-store" }).then((r) => r.json()).then((h) => {
    $("overall").textContent = h.status;
    $("overall").className = h.status;
    const table = $("health");
    table.replaceChildren();
    for (const [name, s] of Object.entries(h.services)) {
      const tr = document.createElement("tr");
      tr.append(cell(name), cell(s.status, s.status), cell(s.detail || ""));
      const sensors = Object.entries(s.sensors || {})
        .map(([k, v]) => `${k}: ${v.state}${v.age_s != null ? " (" + v.age_s.toFixed(1) + " s)" : ""}`);
      tr.append(cell(sensors.join(", ")));
      table.append(tr);
      if (name === "segmenter" && s.info) {
        $("tier").textContent = s.info.tier ?? "–";
        $("density").textContent = s.info.density != null ? (100 * s.info.density).toFixed(1) + " %" : "–";
        $("latency").textContent = s.info.latency_ms ?? "–";
      }
    }
  }).catch(() => { $("overall").textContent = "unreachable"; $("overall").className = "down"; });
}

function get(obj, path) { return path.split(".").reduce((o, k) => (o == null ? o : o[k]), obj); }

function refreshConfig() {
  fetch("config", { cache: "no-store" }).then((r) => r.json()).then((c) => {
    $("version").textContent = c.version;
    if (formFilled) return;
    for (const el of $("tune").elements) {
      if (el.name && el.name !== "token") el.value = get(c.body, el.name);
    }
    formFilled = true;
  }).catch(() => {});
}

$("tune").addEventListener("submit", (ev) => {
  ev.preventDefault();
  $("form-error").textContent = ""; $("form-ok").textContent = "";
  const patch = {};
  let token = "";
  for (const el of ev.target.elements) {
    if (!el.name) continue;
    if (el.name === "token") { token = el.value; continue; }
    const keys = el.name.split(".");
    let o = patch;
    keys.slice(0, -1).forEach((k) => { o = o[k] = o[k] || {}; });
    const v = el.tagName === "SELECT" ? el.value : Number(el.value);
    o[keys[keys.length - 1]] = (el.tagName !== "SELECT" && el.value.trim() === "") ? el.value : v;
  }
  fetch("config", {
    method: "PATCH",
    headers: { "Content-Type": "application/json", "Authorization": "Bearer " + token },
    body: JSON.stringify(patch),
  }).then(async (r) => {
    const body = await r.json().catch(() => ({}));
    if (r.ok) {
      $("form-ok").textContent = `applied: version ${body.version}`;
      $("version").textContent = body.version;
    } else {
      const d = body.detail;
      const msg = Array.isArray(d) ? d.map((e) => `${(e.loc || []).join(".")}: ${e.msg}`).join("\n") : String(d);
      $("form-error").textContent = `refused (${r.status}): ${msg}`;
    }
  }).catch((e) => { $("form-error").textContent = String(e); });
});

$("layer").addEventListener("change", refreshMap);
refreshMap(); refreshHealth(); refreshConfig();
setInterval(refreshMap, 1000);
setInterval(refreshHealth, 1000);
setInterval(refreshConfig, 2000);
