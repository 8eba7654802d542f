// shiftstack view: follows a stack directory through /api/state, /api/events and
// /api/image/<name> (half-float RGB), and shows two of its images side by side under a
// movable split, with exposure and nearest-neighbour zoom. No external assets.
"use strict";

const $ = (id) => document.getElementById(id);

// Half float to float, through a table of all 65536 values.
const HALF = new Float32Array(65536);
(() => {
  for (let h = 0; h < 65536; h++) {
    const s = h & 0x8000 ? -1 : 1, e = (h >> 10) & 0x1f, m = h & 0x3ff;
    HALF[h] = e === 0 ? s * m * 2 ** -24 : e === 31 ? (m ? NaN : s * Infinity) : s * (1 + m / 1024) * 2 ** (e - 15);
  }
})();

// sRGB encoding of [0, 1] in 4096 steps (finer than 8-bit output needs).
const SRGB = new Uint8ClampedArray(4097);
for (let i = 0; i <= 4096; i++) {
  const c = i / 4096;
  SRGB[i] = Math.round(255 * (c <= 0.0031308 ? 12.92 * c : 1.055 * c ** (1 / 2.4) - 0.055));
}

const viewer = {
  token: null, state: null, images: {}, left: "average", right: "filtered",
  split: 0.5, exposure: 0, zoom: "fit", draws: 0, live: false,
};
window.viewer = viewer;

const NAMES = { average: "average", filtered: "filtered", reference: "reference", error: "estimated error" };
const label = (n) => NAMES[n] || `frame ${Number(n.split("/")[1]) + 1}`;

async function loadImage(name, token) {
  const cached = viewer.images[name];
  if (cached && cached.token === token) return cached;
  const r = await fetch(`/api/image/${name}`, { cache: "no-store" });
  if (!r.ok) return null;
  const img = { w: +r.headers.get("X-Width"), h: +r.headers.get("X-Height"),
                data: new Uint16Array(await r.arrayBuffer()), token };
  viewer.images[name] = img;
  return img;
}

function available(state) {
  const names = [];
  for (const n of ["average", "filtered", "reference", "error"]) if (state.images && state.images[n]) names.push(n);
  const k = state.stack ? state.stack.frames_done : 0;
  for (let i = 0; i < k; i++) names.push(`frame/${i}`);
  return names;
}

function fillSelect(sel, names, current) {
  const want = names.join("|");
  if (sel.dataset.names !== want) {
    sel.innerHTML = "";
    for (const n of names) sel.add(new Option(label(n), n));
    sel.dataset.names = want;
  }
  if (names.includes(current)) sel.value = current;
  return sel.value;
}

const fmt = (v, d) => (v === undefined || v === null ? "–" : Number(v).toFixed(d));

function showState(s) {
  $("path").textContent = s.path;
  if (!s.stack) {
    $("frames").textContent = "waiting for the stack…";
    $("message").textContent = s.waiting || "";
    return;
  }
  const st = s.stack, p = s.progress;
  const spp = st.spp.filter((x) => Number.isInteger(x)).reduce((a, b) => a + b, 0);
  $("frames").textContent = `${st.frames_done} / ${st.frames_planned} frames` + (spp ? `, ${spp} spp` : "");
  $("frames").dataset.done = st.frames_done;
  const rows = [[`size`, `${st.width} × ${st.height}`]];
  if (p) {
    rows.push([`previews over`, `${p.frames_done} frames`]);
    if (p.params && p.params.mode) rows.push([`filter`, `mode ${p.params.mode}`]);
    rows.push([`render time`, `${fmt(p.render_seconds, 1)} s`]);
    rows.push([`last preview`, `${fmt(p.preview_seconds, 2)} s`]);
    if (p.estimated_relmse !== undefined && p.estimated_relmse !== null)
      rows.push([`estimated relMSE`, `${fmt(p.estimated_relmse, 5)} (bound ${fmt(p.estimated_relmse_bound, 5)})`]);
    if (p.note) rows.push([`note`, p.note]);
  }
  $("progress").innerHTML = rows.map(([a, b]) => `<div><b>${a}</b> ${b}</div>`).join("");
  const m = p && p.metrics;
  if (m) {
    $("metrics").innerHTML = "<thead><tr><th></th><th>PSNR dB</th><th>relMSE</th><th>FLIP</th></tr></thead><tbody>" +
      ["average", "filtered"].map((n) => `<tr id="metric-${n}"><td>${n}</td><td>${fmt(m[n].psnr, 2)}</td>` +
        `<td>${fmt(m[n].relmse, 4)}</td><td>${fmt(m[n].flip, 4)}</td></tr>`).join("") + "</tbody>";
  } else {
    $("metrics").innerHTML = `<tbody><tr><td>${s.images && s.images.reference ? "reference found, metrics at the next preview" : "no reference.exr in the stack"}</td></tr></tbody>`;
  }
  plot(p ? p.history || [] : []);
  $("message").textContent = s.preview_error || "";
}

// The curves of the plot: PSNR against the reference where there is one, and the
// estimated relMSE as -10 log10, in dB too, so that the three share one axis.
const estDb = (h) => (h.estimated_relmse > 0 ? -10 * Math.log10(h.estimated_relmse) : NaN);
const psnr = (h, key) => (h.metrics ? h.metrics[key].psnr : NaN);
const SERIES = [["PSNR average", "#8ab4f8", (h) => psnr(h, "average")],
                ["PSNR filtered", "#f0b429", (h) => psnr(h, "filtered")],
                ["estimated relMSE as −10 log10", "#e8710a", estDb]];

function plot(history) {
  const c = $("plot"), g = c.getContext("2d");
  g.clearRect(0, 0, c.width, c.height);
  const pts = history.filter((h) => SERIES.some(([, , value]) => isFinite(value(h))));
  const shown = SERIES.filter(([, , value]) => pts.some((h) => isFinite(value(h))));
  $("legend").innerHTML = pts.length > 1
    ? shown.map(([name, color]) => `<span style="--c: ${color}">${name}</span>`).join("") : "";
  c.style.display = pts.length > 1 ? "" : "none";
  // One preview is a point, not a curve: its numbers say more than a chart would.
  if (pts.length === 1) {
    const h = pts[0];
    $("plot-note").textContent = `one preview, at ${h.frames} frames: ` + shown.map(
      ([name, , value]) => `${name} ${value(h).toFixed(2)} dB`).join(", ");
  } else {
    $("plot-note").textContent = pts.length ? "" : "no previews with metrics yet";
  }
  if (pts.length < 2) return;
  const ys = pts.flatMap((h) => SERIES.map(([, , value]) => value(h))).filter(isFinite);
  const x0 = Math.min(...pts.map((h) => h.frames)), x1 = Math.max(...pts.map((h) => h.frames));
  const y0 = Math.floor(Math.min(...ys)), y1 = Math.ceil(Math.max(...ys)) + 0.01;
  const left = 36, right = 8, top = 8, bottom = 18;
  const X = (x) => left + (c.width - left - right) * (x1 > x0 ? (x - x0) / (x1 - x0) : 0.5);
  const Y = (y) => c.height - bottom - (c.height - top - bottom) * (y - y0) / (y1 - y0);
  g.strokeStyle = "#555"; g.strokeRect(left, top, c.width - left - right, c.height - top - bottom);
  g.fillStyle = "#9aa0a6"; g.font = "10px sans-serif";
  g.textAlign = "right";
  g.fillText(`${y1.toFixed(0)} dB`, left - 3, top + 8); g.fillText(`${y0} dB`, left - 3, c.height - bottom);
  g.textAlign = "left"; g.fillText(`${x0}`, left, c.height - 5);
  g.textAlign = "right"; g.fillText(`${x1} frames`, c.width - right, c.height - 5);
  g.textAlign = "left";
  for (const [, color, value] of SERIES) {
    const own = pts.filter((h) => isFinite(value(h)));
    g.strokeStyle = color; g.fillStyle = color; g.beginPath();
    own.forEach((h, i) => { const x = X(h.frames), y = Y(value(h)); i ? g.lineTo(x, y) : g.moveTo(x, y); });
    g.stroke();
    own.forEach((h) => g.fillRect(X(h.frames) - 2, Y(value(h)) - 2, 4, 4));
  }
}

function draw() {
  const a = viewer.images[viewer.left], b = viewer.images[viewer.right];
  const base = a || b;
  if (!base) return;
  const { w, h } = base, canvas = $("canvas");
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  const g = canvas.getContext("2d"), out = g.createImageData(w, h), px = out.data;
  const mult = 2 ** viewer.exposure * 4096, cut = Math.round(viewer.split * w);
  for (let y = 0; y < h; y++) {
    for (let x = 0; x < w; x++) {
      const src = x < cut ? a : b, o = 4 * (y * w + x);
      if (!src || src.w !== w || src.h !== h) { px[o + 3] = 0; continue; }
      const i = 3 * (y * w + x);
      for (let c = 0; c < 3; c++) {
        const v = HALF[src.data[i + c]] * mult;
        px[o + c] = SRGB[v > 0 ? (v < 4096 ? v | 0 : 4096) : 0];
      }
      px[o + 3] = 255;
    }
  }
  g.putImageData(out, 0, 0);
  viewer.draws++;
  layout();
}

function scale() {
  const c = $("canvas");
  if (viewer.zoom !== "fit") return Number(viewer.zoom);
  const view = $("view");
  // Fit fills the pane, enlarging a small image as well as shrinking a large one.
  return Math.min((view.clientWidth - 16) / c.width, (view.clientHeight - 16) / c.height) || 1;
}

function layout() {
  const c = $("canvas"), s = scale();
  c.style.width = `${c.width * s}px`;
  c.style.height = `${c.height * s}px`;
  $("divider").style.left = `${viewer.split * c.width * s}px`;
  $("label-left").textContent = label(viewer.left);
  $("label-right").textContent = label(viewer.right);
  $("zoom-value").textContent = viewer.zoom === "fit" ? `fit (${(100 * s).toFixed(0)}%)` : `${viewer.zoom}×`;
  for (const btn of document.querySelectorAll("[data-zoom]")) btn.classList.toggle("active", btn.dataset.zoom === String(viewer.zoom));
}

async function refresh() {
  let s;
  try {
    s = await (await fetch("/api/state", { cache: "no-store" })).json();
  } catch (e) {
    $("message").textContent = "the viewer's server does not answer";
    return;
  }
  viewer.state = s;
  showState(s);
  const names = available(s);
  if (!names.includes(viewer.left)) viewer.left = names[0] || "average";
  if (!names.includes(viewer.right)) viewer.right = names.includes("filtered") ? "filtered" : names[names.length - 1] || "filtered";
  viewer.left = fillSelect($("left"), names, viewer.left);
  viewer.right = fillSelect($("right"), names, viewer.right);
  await Promise.all([viewer.left, viewer.right].filter((n) => n).map((n) => loadImage(n, s.token)));
  viewer.token = s.token;
  draw();
}

function connect() {
  if (!window.EventSource) { setInterval(refresh, 2000); return; }
  const es = new EventSource("/api/events");
  es.addEventListener("update", (ev) => { if (ev.data !== viewer.token) refresh(); });
  es.onopen = () => { viewer.live = true; $("live").textContent = "live"; $("live").classList.add("on"); };
  es.onerror = () => { viewer.live = false; $("live").textContent = "reconnecting"; $("live").classList.remove("on"); };
}

$("left").addEventListener("change", async (e) => { viewer.left = e.target.value; await loadImage(viewer.left, viewer.token); draw(); });
$("right").addEventListener("change", async (e) => { viewer.right = e.target.value; await loadImage(viewer.right, viewer.token); draw(); });
$("split").addEventListener("input", (e) => { viewer.split = e.target.value / 1000; draw(); });
$("exposure").addEventListener("input", (e) => {
  viewer.exposure = Number(e.target.value);
  $("exposure-value").textContent = `${viewer.exposure >= 0 ? "+" : ""}${viewer.exposure.toFixed(1)} EV`;
  draw();
});
for (const btn of document.querySelectorAll("[data-zoom]")) {
  btn.addEventListener("click", () => { viewer.zoom = btn.dataset.zoom; layout(); });
}
$("view").addEventListener("wheel", (e) => {
  if (!e.ctrlKey && !e.altKey) return;
  e.preventDefault();
  const s = scale(), next = e.deltaY < 0 ? s * 2 : s / 2;
  viewer.zoom = String(Math.min(64, Math.max(0.125, next)));
  layout();
}, { passive: false });
$("canvas").addEventListener("mousemove", (e) => {
  const c = $("canvas"), s = scale(), r = c.getBoundingClientRect();
  const x = Math.floor((e.clientX - r.left) / s), y = Math.floor((e.clientY - r.top) / s);
  const parts = [];
  for (const n of [viewer.left, viewer.right]) {
    const img = viewer.images[n];
    if (img && x >= 0 && y >= 0 && x < img.w && y < img.h) {
      const i = 3 * (y * img.w + x);
      parts.push(`${label(n)}: ${[0, 1, 2].map((c2) => HALF[img.data[i + c2]].toFixed(3)).join(" ")}`);
    }
  }
  $("pixel").textContent = `(${x}, ${y}) ` + parts.join(" | ");
});
window.addEventListener("resize", layout);

// For tests and scripts: a checksum of what the canvas shows.
viewer.canvasHash = () => {
  const c = $("canvas"), d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
  let h = 2166136261;
  for (let i = 0; i < d.length; i++) { h ^= d[i]; h = Math.imul(h, 16777619); }
  return (h >>> 0).toString(16);
};

refresh().then(connect);
