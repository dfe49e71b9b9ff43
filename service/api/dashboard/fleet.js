// The fleet page: every cell of the store this service reads (GET /fleet.json), most urgent
// first, one card each. Plain JavaScript, nothing loaded from elsewhere (the cell may be
// offline). The token and its requests: token.js (loaded first, shared with the dashboard).
"use strict";

const $ = (id) => document.getElementById(id);
const REFRESH_MS = 30000;
const SVG = "http://www.w3.org/2000/svg";

function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined && text !== null) e.textContent = text;
  return e;
}

function relative(iso) {
  if (!iso) return "";
  const s = (Date.parse(iso) - Date.now()) / 1000;
  const a = Math.abs(s);
  let t;
  if (a < 120) t = `${Math.round(a)} s`;
  else if (a < 7200) t = `${Math.round(a / 60)} min`;
  else if (a < 172800) t = `${Math.round(a / 3600)} h`;
  else t = `${Math.round(a / 86400)} days`;
  return s < 0 ? `${t} ago` : `in ${t}`;
}

function when(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  return `${d.toISOString().slice(0, 16).replace("T", " ")} UTC (${relative(iso)})`;
}

const fmt = (v, digits) => (v === null || v === undefined ? "?" : Number(v).toFixed(digits));
// +0.123; a value that rounds to zero is 0.000, never -0.000
function signed(v, digits) {
  if (v === null || v === undefined) return "?";
  const t = Number(v).toFixed(digits);
  return Number(t) === 0 ? Math.abs(Number(t)).toFixed(digits) : (Number(t) > 0 ? "+" : "") + t;
}
const vec = (v, digits) => (v ? "[" + v.map((x) => fmt(x, digits)).join(", ") + "]" : "?");

// The drift of the last verifies as a fraction of the cell's limit (the larger of mm/limit
// and deg/limit), the limit dashed: one line per cell, read at a glance.
function sparkline(cell) {
  const pts = cell.drift_trend.points;
  const w = 300, h = 48, pad = 4;
  const svg = document.createElementNS(SVG, "svg");
  svg.setAttribute("class", "spark");
  svg.setAttribute("viewBox", `0 0 ${w} ${h}`);
  svg.setAttribute("preserveAspectRatio", "none");
  svg.setAttribute("role", "img");
  const lim = cell.limits;
  const ratio = pts.map((p) => Math.max(p.translation_mm / lim.drift_translation_mm,
                                        p.rotation_deg / lim.drift_rotation_deg));
  const top = Math.max(1.25, ...ratio.map((r) => r * 1.1));
  const y = (r) => h - pad - (r / top) * (h - 2 * pad);
  const limit = document.createElementNS(SVG, "line");
  limit.setAttribute("class", "limit");
  limit.setAttribute("x1", 0); limit.setAttribute("x2", w);
  limit.setAttribute("y1", y(1)); limit.setAttribute("y2", y(1));
  svg.appendChild(limit);
  const title = document.createElementNS(SVG, "title");
  title.textContent = pts.length ? `drift of the last ${pts.length} verifies against the limit`
                                 : "no verify with a drift figure yet";
  svg.appendChild(title);
  if (pts.length) {
    const t = pts.map((p) => Date.parse(p.at));
    const t0 = Math.min(...t), span = Math.max(1, Math.max(...t) - t0);
    const x = (k) => (pts.length === 1 ? w - pad : pad + ((t[k] - t0) / span) * (w - 2 * pad));
    const line = document.createElementNS(SVG, "polyline");
    line.setAttribute("class", "line");
    line.setAttribute("points", ratio.map((r, k) => `${x(k).toFixed(1)},${y(r).toFixed(1)}`).join(" "));
    svg.appendChild(line);
    const last = document.createElementNS(SVG, "circle");
    const k = pts.length - 1;
    last.setAttribute("class", "last" + (ratio[k] > 1 ? " over" : ""));
    last.setAttribute("cx", x(k)); last.setAttribute("cy", y(ratio[k])); last.setAttribute("r", 3.5);
    svg.appendChild(last);
  }
  return svg;
}

function fact(dl, name, value, cls) {
  dl.appendChild(el("dt", "", name));
  const dd = el("dd", cls || "", value);
  dd.dataset.fact = name;
  dl.appendChild(dd);
}

function card(cell) {
  const c = el("section", "cellcard " + cell.status);
  c.dataset.cell = cell.cell_id;
  c.dataset.status = cell.status;
  const h = el("h2");
  h.appendChild(el("span", "id", cell.cell_id));
  if (cell.running_mode) h.appendChild(el("span", "busy", `${cell.running_mode} running`));
  h.appendChild(el("span", "badge " + cell.status, cell.status));
  c.appendChild(h);
  if (cell.reasons.length) {
    const ul = el("ul", "reasons");
    for (const r of cell.reasons) ul.appendChild(el("li", "", r));
    c.appendChild(ul);
  }
  const dl = el("dl", "facts");
  const a = cell.active_transform;
  if (a) {
    fact(dl, "transform", `${a.name || "?"} ${vec(a.translation_mm, 1)} mm, ${vec(a.rotation_vector_deg, 2)} deg`);
    fact(dl, "1-sigma", `${fmt(a.translation_mm_1sigma, 3)} mm, ${fmt(a.rotation_deg_1sigma, 4)} deg (statistical)`);
  } else {
    fact(dl, "transform", "none active");
  }
  const cal = cell.last_calibration;
  fact(dl, "calibrated", cal ? `${when(cal.finished_at)} · ${cal.verdict.replace("_", " ")}` : "never");
  const v = cell.last_verify;
  let verify = "never";
  if (v) {
    verify = `${when(v.finished_at)} · ${v.verdict.replace("_", " ")}`;
    if (v.drift_translation_mm !== null) verify += ` · ${fmt(v.drift_translation_mm, 3)} mm, ${fmt(v.drift_rotation_deg, 4)} deg`;
  }
  fact(dl, "verified", verify);
  const tr = cell.drift_trend;
  const n = tr.points.length;
  let trend = n ? `last ${n} ${n === 1 ? "verify" : "verifies"}` : "no drift figures yet";
  if (tr.slope_translation_mm_per_week !== null) {
    trend += ` · ${signed(tr.slope_translation_mm_per_week, 3)} mm/week, ${signed(tr.slope_rotation_deg_per_week, 4)} deg/week`;
  }
  if (tr.days_to_limit !== null) trend += ` · limit in ${fmt(tr.days_to_limit, 1)} days`;
  fact(dl, "drift trend", trend);
  fact(dl, "next verify", cell.next_verify_at ? `${when(cell.next_verify_at)} · ${cell.next_verify_schedule}` : "not scheduled");
  c.appendChild(dl);
  c.appendChild(sparkline(cell));
  c.appendChild(el("div", "spark-caption",
    `drift against the limit ${cell.limits.drift_translation_mm} mm / ${cell.limits.drift_rotation_deg} deg (dashed)`));
  return c;
}

function summary(doc) {
  const box = $("summary");
  box.replaceChildren();
  const counts = {};
  for (const c of doc.cells) counts[c.status] = (counts[c.status] || 0) + 1;
  box.appendChild(el("span", "pill", `${doc.cells.length} cells`));
  for (const s of doc.statuses) {
    if (counts[s]) {
      const p = el("span", "pill " + s, `${counts[s]} ${s}`);
      p.dataset.status = s;
      box.appendChild(p);
    }
  }
}

async function refresh() {
  try {
    const doc = await apiJson("/fleet.json");
    $("cells").replaceChildren(...doc.cells.map(card));
    $("empty").hidden = doc.cells.length > 0;
    summary(doc);
    $("updated").textContent = "updated " + new Date(doc.generated_at).toLocaleTimeString();
    $("message").hidden = true;
    document.body.dataset.loaded = "yes";
  } catch (e) {
    const m = $("message");
    m.textContent = "cannot read the fleet: " + e.message;
    m.className = "message bad";
    m.hidden = false;
  }
}

$("btn-token").onclick = () => { if (askToken()) refresh(); };
refresh();
setInterval(refresh, REFRESH_MS);
