// difflight view: the lecture's ex11_01 and ex11_02 pages on WebGL 1, drawn with the GLSL
// sources of difflight.reference (fetched from /shaders.json, never copied here) and the
// scene, vertex layout and float32 uniforms that Python computes (/scene.json).
//
// window.difflight is the test hook (docs/browser.md, "The page hook, for automation"): its
// methods wait for its `ready` promise and return Promises: render(params) -> base64 RGBA, top
// row first; pixels(); state(); set(params); setTarget(url); loss(params?); lossCurve(values?,
// params?); ... and the properties renderer, ready.

import * as mat4 from "./mat4.js";

const $ = (id) => document.getElementById(id);
const canvas = $("canvas");
const PARAM_KEYS = ["color", "ambient", "shininess", "k", "toon_levels", "toon_thresholds", "light_direction", "light_position", "specular", "light_intensity"];
const CHOICE_KEYS = ["model", "interp", "light", "angle"];
// The loss curve's default shininess grid: 4, 8, ..., 128.
const CURVE_GRID = Array.from({ length: 32 }, (_, i) => 4 * (i + 1));

let gl = null;
let uintIndex = null;
let shaders = null;
let scene = null;          // /scene.json
let buffers = null;
const programs = new Map();
let state = null;          // the controls' parameters
let ambientTouched = false;
let angle = 0;             // degrees about the world's y axis; 0: the scene's own matrices
let turning = false;
let lastT = null;
let target = null;         // {width, height, rgba: Uint8ClampedArray, mask count}
let curve = null;          // {shininess, loss}
let curveTimer = null;
let currentLoss = null;

// --- decoding ---------------------------------------------------------------------------------

function fromBase64(text, Type) {
  const bin = atob(text);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  return new Type(bytes.buffer);
}

function toBase64(bytes) {
  let s = "";
  const chunk = 0x8000;
  for (let i = 0; i < bytes.length; i += chunk) s += String.fromCharCode.apply(null, bytes.subarray(i, i + chunk));
  return btoa(s);
}

async function fetchJSON(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
  return r.json();
}

// --- GL ---------------------------------------------------------------------------------------

function compile(type, source, key) {
  const sh = gl.createShader(type);
  gl.shaderSource(sh, source);
  gl.compileShader(sh);
  if (!gl.getShaderParameter(sh, gl.COMPILE_STATUS)) {
    const log = gl.getShaderInfoLog(sh);
    throw new Error(`${key}: ${type === gl.VERTEX_SHADER ? "vertex" : "fragment"} shader does not compile: ${log}`);
  }
  return sh;
}

function program(model, interp, light) {
  const key = `${model}/${interp}/${light}`;
  if (programs.has(key)) return programs.get(key);
  const src = shaders[key];
  if (!src) throw new Error(`no program ${key}`);
  const p = gl.createProgram();
  gl.attachShader(p, compile(gl.VERTEX_SHADER, src.vs, key));
  gl.attachShader(p, compile(gl.FRAGMENT_SHADER, src.fs, key));
  gl.linkProgram(p);
  if (!gl.getProgramParameter(p, gl.LINK_STATUS)) throw new Error(`${key}: does not link: ${gl.getProgramInfoLog(p)}`);
  const uniforms = [];
  const n = gl.getProgramParameter(p, gl.ACTIVE_UNIFORMS);
  for (let i = 0; i < n; i++) {
    const info = gl.getActiveUniform(p, i);
    uniforms.push({ name: info.name, type: info.type, loc: gl.getUniformLocation(p, info.name) });
  }
  const entry = { program: p, uniforms, position: gl.getAttribLocation(p, "aVertexPosition"), normal: gl.getAttribLocation(p, "aVertexNormal") };
  programs.set(key, entry);
  return entry;
}

function makeBuffers() {
  if (buffers) for (const b of [buffers.indexed, buffers.index, buffers.flat]) if (b) gl.deleteBuffer(b);
  const v = scene.vertices;
  let data = fromBase64(v.indexed.data, Float32Array);
  let index = fromBase64(v.indexed.index, Uint32Array);
  let indexType = gl.UNSIGNED_INT;
  let indexedCount = v.indexed.count;
  let drawArrays = false;
  if (!uintIndex) {
    if (data.length / 6 <= 65536) {
      index = Uint16Array.from(index);
      indexType = gl.UNSIGNED_SHORT;
    } else {  // no 32-bit indices: unweld (the vertex shader gives the same values per vertex)
      const out = new Float32Array(index.length * 6);
      index.forEach((k, i) => out.set(data.subarray(k * 6, k * 6 + 6), i * 6));
      data = out;
      drawArrays = true;
    }
  }
  const mk = (target, array) => {
    const b = gl.createBuffer();
    gl.bindBuffer(target, b);
    gl.bufferData(target, array, gl.STATIC_DRAW);
    return b;
  };
  buffers = {
    indexed: mk(gl.ARRAY_BUFFER, data),
    index: drawArrays ? null : mk(gl.ELEMENT_ARRAY_BUFFER, index),
    indexType, indexedCount, drawArrays,
    flat: mk(gl.ARRAY_BUFFER, fromBase64(v.flat.data, Float32Array)),
    flatCount: v.flat.count,
  };
}

// The matrices of the turning mesh, computed here (float64, then float32 like Python's).
function jsMatrices(deg) {
  const c = scene.camera, t = scene.transform;
  const view = mat4.lookAt(c.eye, c.target, c.up);
  const model = mat4.multiply(mat4.rotation(1, deg), mat4.modelMatrix(t.translate, t.rotate_deg, t.scale));
  const mv = mat4.multiply(view, model);
  const [w, h] = scene.size;
  return {
    uMVMatrix: Array.from(new Float32Array(mv)),
    uNMatrix: Array.from(new Float32Array(mat4.normalFromMat4(mv))),
    uPMatrix: Array.from(new Float32Array(mat4.perspective(c.fovy_deg * Math.PI / 180, w / h, c.near, c.far))),
    uLightMatrix: Array.from(new Float32Array(view)),
  };
}

function uniformValues(p, deg) {
  const u = { ...scene.uniforms };
  if (deg) Object.assign(u, jsMatrices(deg));
  u.uColor = p.color;
  u.uAmbient = p.ambient;
  u.uShininess = [p.shininess];
  u.uK = [p.k];
  u.uToonThresholds = p.toon_thresholds;
  u.uToonLevels = p.toon_levels;
  u.uLightDirection = p.light_direction;
  u.uPointLightLocation = p.light_position;
  u.uSpecular = p.specular || p.color;  // none: the highlight follows the colour
  u.uLightIntensity = [p.light_intensity];
  return u;
}

function setUniform(info, value) {
  const v = new Float32Array(value);
  switch (info.type) {
    case gl.FLOAT: gl.uniform1fv(info.loc, v); break;
    case gl.FLOAT_VEC3: gl.uniform3fv(info.loc, v); break;
    case gl.FLOAT_VEC4: gl.uniform4fv(info.loc, v); break;
    case gl.FLOAT_MAT3: gl.uniformMatrix3fv(info.loc, false, v); break;
    case gl.FLOAT_MAT4: gl.uniformMatrix4fv(info.loc, false, v); break;
    default: throw new Error(`uniform ${info.name}: unexpected type ${info.type}`);
  }
}

// Draw the scene with full parameters p (model, interp, light, and every PARAM_KEYS entry).
function draw(p, deg = 0) {
  const prog = program(p.model, p.interp, p.light);
  gl.useProgram(prog.program);
  const u = uniformValues(p, deg);
  for (const info of prog.uniforms) {
    if (!(info.name in u)) throw new Error(`uniform ${info.name}: no value`);
    setUniform(info, u[info.name]);
  }
  const flat = p.interp === "flat";
  gl.bindBuffer(gl.ARRAY_BUFFER, flat ? buffers.flat : buffers.indexed);
  for (const [loc, offset] of [[prog.position, 0], [prog.normal, 12]]) {
    if (loc < 0) continue;
    gl.enableVertexAttribArray(loc);
    gl.vertexAttribPointer(loc, 3, gl.FLOAT, false, 24, offset);
  }
  const [w, h] = scene.size;
  gl.viewport(0, 0, w, h);
  gl.disable(gl.CULL_FACE);
  gl.disable(gl.BLEND);
  gl.disable(gl.DITHER);
  gl.enable(gl.DEPTH_TEST);
  gl.depthFunc(gl.LESS);
  gl.depthMask(true);
  gl.colorMask(true, true, true, true);
  const bg = scene.background;
  gl.clearColor(bg[0], bg[1], bg[2], 0.0);
  gl.clearDepth(1.0);
  gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
  if (flat) {
    gl.drawArrays(gl.TRIANGLES, 0, buffers.flatCount);
  } else if (buffers.drawArrays) {
    gl.drawArrays(gl.TRIANGLES, 0, buffers.indexedCount);
  } else {
    gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, buffers.index);
    gl.drawElements(gl.TRIANGLES, buffers.indexedCount, buffers.indexType, 0);
  }
}

// The canvas as RGBA bytes, top row first (GL's rows are bottom-up: flip once, here).
function readTop() {
  const [w, h] = scene.size;
  const raw = new Uint8Array(w * h * 4);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, raw);
  const out = new Uint8Array(w * h * 4);
  const row = w * 4;
  for (let y = 0; y < h; y++) out.set(raw.subarray((h - 1 - y) * row, (h - y) * row), y * row);
  return out;
}

// --- parameters -------------------------------------------------------------------------------

function sceneParams(model) {
  const p = structuredClone(scene.params);
  const m = model || scene.model;
  return { model: m, interp: scene.interp, light: scene.light, ...p, ambient: scene.ambient_by_model[m] };
}

// Full parameters from a partial dict: missing keys take the scene's values.
function complete(partial, base) {
  const known = new Set([...PARAM_KEYS, ...CHOICE_KEYS]);
  for (const k of Object.keys(partial)) if (!known.has(k)) throw new Error(`params: unknown key ${k}; expected among ${[...known].join(", ")}`);
  const p = { ...(base || sceneParams(partial.model)), ...structuredClone(partial) };
  if (typeof p.ambient === "number") p.ambient = [p.ambient, p.ambient, p.ambient];
  if (!scene.choices.all_models.includes(p.model)) throw new Error(`params: model: expected one of ${scene.choices.all_models.join(", ")}, got ${p.model}`);
  if (!scene.choices.all_interps.includes(p.interp)) throw new Error(`params: interp: expected one of ${scene.choices.all_interps.join(", ")}, got ${p.interp}`);
  if (!scene.choices.lights.includes(p.light)) throw new Error(`params: light: expected one of ${scene.choices.lights.join(", ")}, got ${p.light}`);
  return p;
}

// --- the loss ---------------------------------------------------------------------------------

// MSE per masked channel in [0, 1] units (difflight.fitting's loss, here on the 8-bit image):
// the mask is the target's alpha > 0.
function lossOf(px) {
  if (!target) return null;
  const t = target.rgba;
  let s = 0, n = 0;
  for (let i = 0; i < t.length; i += 4) {
    if (t[i + 3] === 0) continue;
    n++;
    for (let c = 0; c < 3; c++) { const d = px[i + c] - t[i + c]; s += d * d; }
  }
  return n ? s / (255 * 255) / (3 * n) : null;
}

function targetFits() {
  return target && target.width === scene.size[0] && target.height === scene.size[1];
}

function computeCurve(values, p) {
  const ss = values || CURVE_GRID;
  const base = p || state;
  const loss = ss.map((s) => { draw({ ...base, shininess: s }, 0); return lossOf(readTop()); });
  return { shininess: ss.slice(), loss };
}

function plotCurve() {
  const c = $("curve"), ctx = c.getContext("2d");
  ctx.clearRect(0, 0, c.width, c.height);
  const note = $("curve-note");
  if (!curve || !targetFits()) { note.textContent = target ? "the target's size differs from the scene's" : "load a target to see the loss against shininess"; return; }
  const { shininess: xs, loss: ys } = curve;
  const L = 36, R = 8, T = 8, B = 22, W = c.width - L - R, H = c.height - T - B;
  const x0 = Math.min(...xs), x1 = Math.max(...xs);
  // log10 of the loss: the dip at the fit's answer is orders of magnitude deep; 0 sits at the floor
  const all = [...ys, currentLoss ?? 0].filter((y) => y > 0);
  const top = Math.log10(Math.max(...all, 1e-12));
  const floor = Math.min(Math.log10(Math.min(...all, 1)) - 0.3, top - 1);
  const X = (x) => L + ((x - x0) / (x1 - x0)) * W;
  const Y = (y) => T + H - ((Math.max(y > 0 ? Math.log10(y) : floor, floor) - floor) / (top - floor)) * H;
  const y1 = 10 ** top;
  ctx.strokeStyle = "#666"; ctx.lineWidth = 1;
  ctx.strokeRect(L, T, W, H);
  ctx.fillStyle = "#aaa"; ctx.font = "10px sans-serif";
  ctx.fillText(y1.toExponential(0), 2, T + 8);
  ctx.fillText((10 ** floor).toExponential(0), 2, T + H);
  ctx.fillText("log", 2, T + H / 2);
  ctx.fillText(`shininess ${x0} .. ${x1}`, L, c.height - 6);
  ctx.strokeStyle = "#4af"; ctx.lineWidth = 1.5; ctx.beginPath();
  xs.forEach((x, i) => (i ? ctx.lineTo(X(x), Y(ys[i])) : ctx.moveTo(X(x), Y(ys[i]))));
  ctx.stroke();
  const best = ys.indexOf(Math.min(...ys));
  ctx.fillStyle = "#4f4"; ctx.beginPath(); ctx.arc(X(xs[best]), Y(ys[best]), 3, 0, 2 * Math.PI); ctx.fill();
  const s = Math.min(Math.max(state.shininess, x0), x1);
  ctx.strokeStyle = "#f84"; ctx.beginPath(); ctx.moveTo(X(s), T); ctx.lineTo(X(s), T + H); ctx.stroke();
  if (currentLoss !== null) { ctx.fillStyle = "#f84"; ctx.beginPath(); ctx.arc(X(s), Y(currentLoss), 3.5, 0, 2 * Math.PI); ctx.fill(); }
  const uses = state.model === "phong" || state.model === "blinn";
  note.textContent = `lowest at shininess ${xs[best]} (loss ${ys[best].toPrecision(3)}); orange: the current shininess` +
    (uses ? "" : ` (the ${state.model} model does not use shininess: the curve is flat)`) +
    (turning ? "; the curve is at the scene's pose, the live loss at the turned one" : "");
}

function refreshCurve() {
  curve = targetFits() ? computeCurve(null, state) : null;
  redraw();
}

function scheduleCurve() {
  clearTimeout(curveTimer);
  curveTimer = setTimeout(refreshCurve, 120);
}

async function setTarget(url) {
  const img = new Image();
  img.src = url;
  await img.decode();
  const c = document.createElement("canvas");
  c.width = img.naturalWidth; c.height = img.naturalHeight;
  const ctx = c.getContext("2d", { willReadFrequently: true });
  ctx.drawImage(img, 0, 0);
  const data = ctx.getImageData(0, 0, c.width, c.height).data;
  target = { width: c.width, height: c.height, rgba: data };
  const th = $("target-thumb"), tctx = th.getContext("2d");
  tctx.clearRect(0, 0, th.width, th.height);
  const k = Math.min(th.width / c.width, th.height / c.height);
  tctx.drawImage(c, 0, 0, c.width * k, c.height * k);
  refreshCurve();
  return { width: target.width, height: target.height };
}

// --- the controls -----------------------------------------------------------------------------

const hex = (c) => "#" + c.map((x) => Math.round(Math.min(Math.max(x, 0), 1) * 255).toString(16).padStart(2, "0")).join("");
const unhex = (h) => [1, 3, 5].map((i) => parseInt(h.slice(i, i + 2), 16) / 255);

function fillSelect(id, options, value) {
  const sel = $(id);
  sel.innerHTML = "";
  for (const o of options) sel.add(new Option(o, o, false, o === value));
  sel.value = value;
}

function lightVec() {
  return state.light === "point" ? "light_position" : "light_direction";
}

function showControls() {
  fillSelect("model", scene.choices.models, state.model);
  fillSelect("interp", scene.choices.interps, state.interp);
  fillSelect("light", scene.choices.lights, state.light);
  $("color").value = hex(state.color);
  for (const [id, v] of [["shininess", state.shininess], ["k", state.k], ["ambient", state.ambient[0]]]) {
    $(id).value = v;
    $(`${id}-out`).value = Number(v).toFixed(id === "shininess" ? 1 : 2);
  }
  const lv = state[lightVec()];
  $("light-legend").textContent = state.light === "point" ? "Light position (world space)" : "Light direction (world space, the way it travels)";
  ["x", "y", "z"].forEach((a, i) => { $(`light-${a}`).value = lv[i]; $(`light-${a}-out`).value = Number(lv[i]).toFixed(2); });
  $("turn").checked = turning;
}

function redraw() {
  draw(state, angle);
  currentLoss = targetFits() ? lossOf(readTop()) : null;
  $("loss").value = currentLoss === null ? (target ? "target size differs from the scene's" : "no target") : currentLoss.toExponential(4);
  $("info").textContent = `${scene.mesh}, ${scene.size[0]}x${scene.size[1]}: ${state.model} reflection, ${state.interp} interpolation, ${state.light} light` +
    (angle ? `, turned ${angle.toFixed(0)}°` : "");
  plotCurve();
}

function onControl(ev) {
  const id = ev.target.id;
  if (id === "model") {
    state.model = ev.target.value;
    if (!ambientTouched) state.ambient = scene.ambient_by_model[state.model].slice();
  } else if (id === "interp") state.interp = ev.target.value;
  else if (id === "light") state.light = ev.target.value;
  else if (id === "color") state.color = unhex(ev.target.value);
  else if (id === "shininess" || id === "k") state[id] = Number(ev.target.value);
  else if (id === "ambient") { const a = Number(ev.target.value); state.ambient = [a, a, a]; ambientTouched = true; }
  else if (id.startsWith("light-")) state[lightVec()]["xyz".indexOf(id.slice(-1))] = Number(ev.target.value);
  showControls();
  redraw();
  if (id !== "shininess" && ev.type === "change") scheduleCurve();
}

function frame(t) {
  if (!turning) return;
  if (lastT !== null) angle = (angle + (t - lastT) * 0.03) % 360;
  lastT = t;
  redraw();
  requestAnimationFrame(frame);
}

function setTurning(on) {
  turning = on;
  lastT = null;
  if (on) requestAnimationFrame(frame);
  else { angle = 0; redraw(); }
}

// --- loading ----------------------------------------------------------------------------------

async function loadScene(query) {
  scene = await fetchJSON("scene.json" + (query || ""));
  const [w, h] = scene.size;
  canvas.width = w; canvas.height = h;
  makeBuffers();
  state = sceneParams();
  ambientTouched = false;
  angle = 0;
  curve = null;
  const page = scene.page || "scene";
  for (const a of document.querySelectorAll("#pages a")) a.classList.toggle("current", a.id === `page-${page}`);
  document.title = `difflight view: ${scene.page || scene.source}`;
  showControls();
  if (targetFits()) curve = computeCurve(null, state);
  redraw();
}

async function init() {
  gl = canvas.getContext("webgl", { alpha: true, antialias: false, depth: true, stencil: false, premultipliedAlpha: false, preserveDrawingBuffer: true });
  if (!gl) throw new Error("WebGL is not available in this browser");
  uintIndex = gl.getExtension("OES_element_index_uint");
  const dbg = gl.getExtension("WEBGL_debug_renderer_info");
  const renderer = dbg ? gl.getParameter(dbg.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
  hook.renderer = renderer;
  hook.version = gl.getParameter(gl.VERSION);
  $("renderer").textContent = `WebGL renderer: ${renderer}; ${hook.version}; depth bits ${gl.getParameter(gl.DEPTH_BITS)}`;
  shaders = await fetchJSON("shaders.json");
  const q = new URLSearchParams(location.search).get("preset");
  await loadScene(q ? `?preset=${encodeURIComponent(q)}` : "");
  for (const id of ["model", "interp", "light", "color", "shininess", "k", "ambient", "light-x", "light-y", "light-z"]) {
    $(id).addEventListener("input", onControl);
    $(id).addEventListener("change", onControl);
  }
  $("turn").addEventListener("change", (ev) => setTurning(ev.target.checked));
  $("reset").addEventListener("click", () => { state = sceneParams(); ambientTouched = false; showControls(); refreshCurve(); });
  $("target-file").addEventListener("change", (ev) => {
    const f = ev.target.files[0];
    if (!f) return;
    const url = URL.createObjectURL(f);
    hook.targetLoaded = setTarget(url).finally(() => URL.revokeObjectURL(url));
  });
  if (scene.target) await setTarget("target.png");
}

// --- the hook ---------------------------------------------------------------------------------

// Every method waits for `ready` (WebGL, the shaders and the scene loaded) and returns a
// Promise, so a call made as soon as the page's script has run works.
const methods = {
  // Draw the scene with these parameters (missing keys: the scene's) and resolve to the canvas
  // as base64 RGBA, top row first. The controls are left as they are.
  render: (params = {}) => {
    const p = complete(params);
    draw(p, p.angle || 0);
    return toBase64(readTop());
  },
  pixels: () => toBase64(readTop()),
  state: () => structuredClone({ ...state, angle }),
  // Set the controls (missing keys: left as they are) and redraw.
  set: (params) => {
    state = complete(params, state);
    if ("ambient" in params) ambientTouched = true;
    showControls();
    refreshCurve();
  },
  scene: () => ({ size: scene.size, source: scene.source, page: scene.page, mesh: scene.mesh, choices: scene.choices }),
  setTarget,
  loss: (params) => {
    if (!targetFits()) return null;
    if (!params) return currentLoss;
    draw(complete(params, state), 0);
    const l = lossOf(readTop());
    redraw();
    return l;
  },
  lossCurve: (values, params) => {
    if (!targetFits()) return null;
    const c = computeCurve(values, params ? complete(params, state) : state);
    redraw();
    return c;
  },
  curve: () => curve && structuredClone(curve),
  jsMatrices: (deg) => jsMatrices(deg || 0),
  compileAll: () => Object.keys(shaders).map((key) => { const [m, i, l] = key.split("/"); program(m, i, l); return key; }),
  reload: (query) => loadScene(query || ""),
};
const hook = {
  renderer: null,  // set once WebGL is up
  version: null,
  targetLoaded: null,
  curveGrid: CURVE_GRID.slice(),
  ready: null,
};
for (const [name, method] of Object.entries(methods)) {
  hook[name] = async (...args) => { await hook.ready; return method(...args); };
}
window.difflight = hook;
hook.ready = init().catch((err) => { console.error(`difflight view: ${err.message}`); throw err; });
