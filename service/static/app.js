// Interplay's page: plain JavaScript over the HTTP API (no build step, no libraries).
// Every call carries the API key from the key field (kept in sessionStorage); errors are the API's
// problem+json, shown next to the field their pointer names.
"use strict";

const $ = (selector, root = document) => root.querySelector(selector);
const $$ = (selector, root = document) => [...root.querySelectorAll(selector)];
const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

// --- the API ---------------------------------------------------------------------------------

class Problem extends Error {
  constructor(status, body) {
    super((body && body.detail) || `HTTP ${status}`);
    this.status = status;
    this.body = body || {};
  }
}

function headers(extra = {}) {
  const key = sessionStorage.getItem("interplay-key");
  return key ? { Authorization: `Bearer ${key}`, ...extra } : extra;
}

async function api(path, options = {}) {
  const response = await fetch(path, { ...options, headers: headers(options.headers || {}) });
  const type = response.headers.get("content-type") || "";
  const body = type.includes("json") ? await response.json() : await response.blob();
  if (!response.ok) throw new Problem(response.status, type.includes("json") ? body : null);
  return body;
}

async function imageInto(img, path) {
  const blob = await api(path);
  if (img.dataset.url) URL.revokeObjectURL(img.dataset.url);
  img.dataset.url = URL.createObjectURL(blob);
  await new Promise((resolve, reject) => {
    img.onload = resolve;
    img.onerror = reject;
    img.src = img.dataset.url;
    img.hidden = false;
  });
}

// Server-sent events over fetch (EventSource cannot send the API key): calls onEvent(type, data)
// for each event and resolves with the `end` event's data.
async function streamEvents(jobId, onEvent) {
  const response = await fetch(`/v1/jobs/${jobId}/events/stream`, { headers: headers() });
  if (!response.ok) throw new Problem(response.status, await response.json());
  const reader = response.body.getReader();
  const decoder = new TextDecoder();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return null;
    buffer += decoder.decode(value, { stream: true });
    let cut;
    while ((cut = buffer.indexOf("\n\n")) >= 0) {
      const message = buffer.slice(0, cut);
      buffer = buffer.slice(cut + 2);
      const fields = {};
      for (const line of message.split("\n")) {
        if (!line || line.startsWith(":")) continue;
        const at = line.indexOf(": ");
        fields[line.slice(0, at)] = line.slice(at + 2);
      }
      if (!fields.event) continue;
      const data = JSON.parse(fields.data);
      if (fields.event === "end") return data;
      onEvent(fields.event, data);
    }
  }
}

// --- errors next to their fields --------------------------------------------------------------

function clearErrors(form) {
  $$(".field-error, .form-error", form).forEach((element) => (element.textContent = ""));
  $$("[aria-invalid]", form).forEach((element) => element.removeAttribute("aria-invalid"));
}

function showProblem(form, error) {
  if (!(error instanceof Problem)) {
    $(".form-error", form).textContent = String(error);
    return;
  }
  const errors = error.body.errors || [];
  let placed = false;
  for (const item of errors) {
    const target = $$(".field-error", form).find((element) => item.pointer.startsWith(element.dataset.for));
    const name = item.pointer.split("/").pop();
    const input = $(`[name="${name}"]`, form);
    if (input) input.setAttribute("aria-invalid", "true");
    if (target) {
      target.textContent = item.message;
      placed = true;
    }
  }
  $(".form-error", form).textContent = placed ? "" : error.message;
  if (!placed && errors.length) $(".form-error", form).textContent = `${error.message}`;
}

// --- navigation and the key -------------------------------------------------------------------

function show(page) {
  $$(".page").forEach((section) => (section.hidden = section.id !== `page-${page}`));
  $$(".tab").forEach((tab) =>
    tab.dataset.page === page ? tab.setAttribute("aria-current", "page") : tab.removeAttribute("aria-current"),
  );
  location.hash = page;
  if (page === "jobs") refreshJobs();
}

function setUpKey() {
  const field = $("#api-key");
  field.value = sessionStorage.getItem("interplay-key") || "";
  field.addEventListener("change", () => {
    sessionStorage.setItem("interplay-key", field.value.trim());
    loadChoices();
  });
}

// --- forest -----------------------------------------------------------------------------------

let forestSchema = null;
let forestId = null;

function defaultsOf(schema, ref) {
  const name = ref.split("/").pop();
  return (forestSchema.$defs || {})[name] || {};
}

async function loadChoices() {
  try {
    const types = await api("/v1/job-types");
    const forest = types.data.find((entry) => entry.name === "forest.solve");
    forestSchema = forest.input_schema;
    const algorithm = $("#forest-algorithm");
    const current = algorithm.value;
    algorithm.innerHTML = "";
    // forest.solve's input is one model per algorithm (a discriminated oneOf); the one whose
    // `algorithm` has a default is what a request without it gets
    const variants = forestSchema.oneOf.map((entry) => defaultsOf(forestSchema, entry.$ref));
    const fallback = variants.map((variant) => variant.properties.algorithm.default).find(Boolean);
    for (const name of Object.keys(forestSchema.discriminator.mapping)) {
      algorithm.add(new Option(name, name, false, name === (current || fallback)));
    }
    const common = variants[0].properties.params;
    const paramsRef = common.$ref || (common.allOf || [{}])[0].$ref;
    const params = defaultsOf(forestSchema, paramsRef).properties || {};
    const box = $("#forest-params");
    $$("label", box).forEach((label) => label.remove());
    for (const [name, spec] of Object.entries(params)) {
      if (typeof spec.default !== "number") continue;
      const label = document.createElement("label");
      label.textContent = `${spec.title || name} `;
      const input = document.createElement("input");
      Object.assign(input, { type: "number", name, value: spec.default, step: "any" });
      input.dataset.param = name;
      const error = document.createElement("span");
      error.className = "field-error";
      error.dataset.for = `/input/params/${name}`;
      label.append(input, error);
      box.append(label);
    }
    const models = await api("/v1/models");
    const policies = $("#forest-model");
    policies.innerHTML = "";
    for (const model of models.data.filter((entry) => entry.kind === "forest_policy")) {
      policies.add(new Option(`${model.name} (m = ${model.guards}, n = ${model.lumberjacks})`, model.name));
    }
    const choices = $("#trajectory-models");
    $$("label", choices).forEach((label) => label.remove());
    const names = ["cvm", ...models.data.filter((entry) => entry.kind !== "forest_policy").map((entry) => entry.name)];
    names.forEach((name, index) => {
      const label = document.createElement("label");
      const box = document.createElement("input");
      Object.assign(box, { type: "checkbox", name: "model", value: name, checked: index < 2 });
      label.append(box, ` ${name}`);
      choices.append(label);
    });
    togglePolicy();
  } catch (error) {
    showProblem($("#forest-solve"), error);
  }
}

function togglePolicy() {
  const policy = $("#forest-algorithm").value === "policy";
  $("#policy-model-row").hidden = !policy;
  $("#policy-refine-row").hidden = !policy;
}

async function uploadForest(event) {
  event.preventDefault();
  const form = event.target;
  clearErrors(form);
  const source = new FormData(form).get("source");
  try {
    let info;
    if (source === "image") {
      const body = new FormData();
      const file = form.elements.file.files[0];
      if (file) body.append("file", file);
      body.append("density", form.elements.density.value);
      body.append("trees_total", form.elements.trees_total.value);
      info = await api("/v1/forests", { method: "POST", body });
    } else {
      let payload;
      if (source === "preset") payload = { preset: form.elements.preset.value };
      else {
        try {
          payload = { trees: JSON.parse(form.elements.trees.value) };
        } catch (error) {
          throw new Error(`the tree list is not JSON: ${error.message}`);
        }
      }
      info = await api("/v1/forests", {
        method: "POST",
        body: JSON.stringify(payload),
        headers: { "Content-Type": "application/json" },
      });
    }
    forestId = info.id;
    $("#forest-info").textContent = `${info.kind} forest ${info.preset || ""} · ${Math.round(info.trees_total)} trees · id ${info.id}`;
    await imageInto($("#forest-image"), info.urls.image);
    $("#forest-submit").disabled = false;
  } catch (error) {
    showProblem(form, error);
  }
}

async function solveForest(event) {
  event.preventDefault();
  const form = event.target;
  clearErrors(form);
  const params = {};
  $$("[data-param]", form).forEach((input) => (params[input.dataset.param] = Number(input.value)));
  const input = {
    forest: forestId,
    algorithm: form.elements.algorithm.value,
    guards: Number(form.elements.guards.value),
    lumberjacks: Number(form.elements.lumberjacks.value),
    params,
  };
  if (input.algorithm === "policy") {
    input.model = form.elements.model.value;
    const steps = Number(form.elements.refine_steps.value);
    if (steps) input.refine = { steps };
  }
  const bar = $("#forest-progress");
  const text = $("#forest-progress-text");
  $(".progress", form).hidden = false;
  bar.value = 0;
  $("#forest-result").hidden = true;
  try {
    const job = await api("/v1/jobs", {
      method: "POST",
      body: JSON.stringify({ type: "forest.solve", input }),
      headers: { "Content-Type": "application/json" },
    });
    text.textContent = "queued";
    await streamEvents(job.id, (type, data) => {
      if (type === "progress") bar.value = data.data.fraction || 0;
      text.textContent = data.message;
    });
    const done = await api(`/v1/jobs/${job.id}`);
    bar.value = 1;
    text.textContent = done.status;
    if (done.status !== "succeeded") throw new Problem(done.error?.status || 500, done.error || {});
    await showForestResult(done);
  } catch (error) {
    showProblem(form, error);
  }
}

function number(value) {
  return value === null || value === undefined ? "—" : Number(value).toPrecision(5);
}

async function showForestResult(job) {
  const output = job.output;
  const rows = [
    ["ε_D (exploitability)", output.exploitability, "exploitability"],
    ["value", output.value, "value"],
    ["duality gap", output.duality_gap, "duality_gap"],
    ["m, n", `${output.guards}, ${output.lumberjacks}`, "mn"],
    ["wall time (s)", output.wall_time_s, "wall"],
  ];
  if (output.unrefined_exploitability !== null && output.unrefined_exploitability !== undefined) {
    const kept = output.refinement_kept ? "refined answer kept" : "not lowered: the policy's own answer";
    rows.splice(1, 0, [`ε_D before refining (${kept})`, output.unrefined_exploitability, "unrefined"]);
    if (!output.refinement_kept) {
      rows.splice(2, 0, ["ε_D of the refined strategy (not kept)", output.refined_exploitability, "refined"]);
    }
  }
  $("#forest-numbers").innerHTML = "";
  for (const [label, value, key] of rows) {
    const term = document.createElement("dt");
    term.textContent = label;
    const detail = document.createElement("dd");
    detail.dataset.key = key;
    detail.textContent = typeof value === "string" ? value : number(value);
    $("#forest-numbers").append(term, detail);
  }
  $("#forest-result").hidden = false;
  await imageInto($("#forest-strategy"), job.urls["artifact:strategy.png"]);
  const curve = job.urls["artifact:convergence.png"];
  $("#forest-convergence").hidden = $("#forest-convergence-caption").hidden = !curve;
  if (curve) await imageInto($("#forest-convergence"), curve);
  const link = $("#forest-download");
  if (link.dataset.url) URL.revokeObjectURL(link.dataset.url);
  link.dataset.url = URL.createObjectURL(new Blob([JSON.stringify(job, null, 2)], { type: "application/json" }));
  link.href = link.dataset.url;
  link.download = `forest-solve-${job.id}.json`;
}

// --- coverage ---------------------------------------------------------------------------------

let outline = [];

function drawOutline() {
  const canvas = $("#coverage-canvas");
  const context = canvas.getContext("2d");
  context.clearRect(0, 0, canvas.width, canvas.height);
  context.strokeStyle = "#999";
  context.strokeRect(0.5, 0.5, canvas.width - 1, canvas.height - 1);
  if (!outline.length) return;
  const pixel = ([x, y]) => [((x + 1) / 2) * canvas.width, ((1 - y) / 2) * canvas.height];
  context.beginPath();
  outline.forEach((point, index) => (index ? context.lineTo(...pixel(point)) : context.moveTo(...pixel(point))));
  context.closePath();
  context.fillStyle = "rgba(60, 140, 60, 0.35)";
  context.fill();
  context.strokeStyle = "#225522";
  context.stroke();
}

function addCorner(event) {
  const canvas = event.target;
  const box = canvas.getBoundingClientRect();
  const x = ((event.clientX - box.left) / box.width) * 2 - 1;
  const y = 1 - ((event.clientY - box.top) / box.height) * 2;
  outline.push([Math.round(x * 1000) / 1000, Math.round(y * 1000) / 1000]);
  drawOutline();
}

let coverageBoundary = null;

async function solveCoverage(event) {
  event.preventDefault();
  const form = event.target;
  clearErrors(form);
  const boundary = coverageBoundary || outline;
  const input = {
    forest: { boundary },
    mode: form.elements.mode.value,
    drones: Number(form.elements.drones.value),
    budget: { max_seconds: Number(form.elements.max_seconds.value) },
  };
  if (input.mode === "adversarial") input.lumberjacks = Number(form.elements.lumberjacks.value);
  const bar = $("#coverage-progress");
  $(".progress", form).hidden = false;
  bar.value = 0;
  try {
    const job = await api("/v1/jobs", {
      method: "POST",
      body: JSON.stringify({ type: "coverage.solve", input }),
      headers: { "Content-Type": "application/json" },
    });
    await streamEvents(job.id, (type, data) => {
      if (type === "progress") bar.value = data.data.fraction || 0;
      $("#coverage-progress-text").textContent = data.message;
    });
    const done = await api(`/v1/jobs/${job.id}`);
    if (done.status !== "succeeded") throw new Problem(done.error?.status || 500, done.error || {});
    bar.value = 1;
    const numbers = $("#coverage-numbers");
    numbers.innerHTML = "";
    for (const key of ["exploitability", "value", "coverage", "reward"]) {
      if (done.output[key] === undefined || typeof done.output[key] !== "number") continue;
      const term = document.createElement("dt");
      term.textContent = key;
      const detail = document.createElement("dd");
      detail.textContent = number(done.output[key]);
      numbers.append(term, detail);
    }
    $("#coverage-result").hidden = false;
    const picture = Object.keys(done.urls).find((name) => name.startsWith("artifact:") && name.endsWith(".png"));
    if (picture) await imageInto($("#coverage-image"), done.urls[picture]);
  } catch (error) {
    showProblem(form, error);
  }
}

// --- trajectories -----------------------------------------------------------------------------

let scenes = [];

async function loadScenes() {
  scenes = await (await fetch("/static/scenes.json")).json();
  const select = $("#trajectory-scene");
  scenes.forEach((scene, index) => select.add(new Option(scene.name, index)));
}

function sceneFromRows(text) {
  const tracks = new Map();
  const frames = new Set();
  for (const line of text.split("\n")) {
    const parts = line.trim().split(/\s+/);
    if (parts.length !== 4 || parts.some((part) => !Number.isFinite(Number(part)))) continue;
    const [frame, agent, x, y] = parts.map(Number);
    frames.add(frame);
    if (!tracks.has(agent)) tracks.set(agent, new Map());
    tracks.get(agent).set(frame, [x, y]);
  }
  const kept = [...frames].sort((a, b) => a - b).slice(-8);
  const agents = [...tracks.entries()].map(([agent, track]) => ({
    id: String(agent),
    positions: kept.map((frame) => track.get(frame) || null),
  }));
  return { name: "my rows", agents: agents.filter((agent) => agent.positions.some(Boolean)), future: null };
}

async function predict(event) {
  event.preventDefault();
  const form = event.target;
  clearErrors(form);
  const source = new FormData(form).get("scene-source");
  const scene = source === "bundled" ? scenes[Number($("#trajectory-scene").value)] : sceneFromRows($("#trajectory-rows").value);
  const models = $$('input[name="model"]:checked', form).map((box) => box.value);
  if (!models.length) {
    $(".form-error", form).textContent = "pick at least one model";
    return;
  }
  const horizon = scene.future ? scene.future[0].length : Number($("#trajectory-horizon").value);
  const body = { scene: { agents: scene.agents.map(({ id, positions }) => ({ id, positions })) }, horizon };
  try {
    const results = [];
    for (const model of models) {
      const answer = await api("/v1/predictions", {
        method: "POST",
        body: JSON.stringify({ ...body, model }),
        headers: { "Content-Type": "application/json" },
      });
      results.push({ model, agents: answer.scenes ? answer.scenes[0].agents : answer.agents });
    }
    drawScene(scene, results);
    await offerComparison(scene, models, body);
  } catch (error) {
    showProblem(form, error);
  }
}

// The same comparison drawn by the server (POST /v1/predictions/compare), to download as a PNG.
async function offerComparison(scene, models, body) {
  const link = $("#trajectory-download");
  link.hidden = true;
  const request = { ...body, models: models.slice(0, 6) };
  if (scene.future) request.truth = Object.fromEntries(scene.agents.map((agent, index) => [agent.id, scene.future[index]]));
  const picture = await api("/v1/predictions/compare", {
    method: "POST",
    body: JSON.stringify(request),
    headers: { "Content-Type": "application/json" },
  });
  if (link.href) URL.revokeObjectURL(link.href);
  link.href = URL.createObjectURL(picture);
  link.hidden = false;
}

function drawScene(scene, results) {
  const svg = $("#trajectory-plot");
  svg.innerHTML = "";
  const points = [];
  scene.agents.forEach((agent) => agent.positions.forEach((point) => point && points.push(point)));
  (scene.future || []).forEach((track) => track.forEach((point) => points.push(point)));
  results.forEach((result) => result.agents.forEach((agent) => agent.predicted.forEach((point) => points.push(point))));
  const xs = points.map((p) => p[0]);
  const ys = points.map((p) => p[1]);
  const span = Math.max(Math.max(...xs) - Math.min(...xs), Math.max(...ys) - Math.min(...ys), 1e-6) * 1.1;
  const cx = (Math.max(...xs) + Math.min(...xs)) / 2;
  const cy = (Math.max(...ys) + Math.min(...ys)) / 2;
  const pixel = ([x, y]) => `${(200 + ((x - cx) / span) * 380).toFixed(1)},${(200 - ((y - cy) / span) * 380).toFixed(1)}`;
  const path = (track, className, colour, extra = {}) => {
    const element = document.createElementNS("http://www.w3.org/2000/svg", "polyline");
    element.setAttribute("points", track.filter(Boolean).map(pixel).join(" "));
    element.setAttribute("class", className);
    element.setAttribute("stroke", colour);
    for (const [name, value] of Object.entries(extra)) element.setAttribute(name, value);
    svg.append(element);
  };
  scene.agents.forEach((agent, index) => {
    path(agent.positions, "observed", "#333");
    if (scene.future) {
      const last = agent.positions.filter(Boolean).slice(-1);
      path([...last, ...scene.future[index]], "truth", "#333");
    }
  });
  scaleBar(svg, span / 380, scene.unit || "");
  const rows = $("#trajectory-scores tbody");
  rows.innerHTML = "";
  results.forEach((result, modelIndex) => {
    const colour = COLOURS[modelIndex % COLOURS.length];
    let ade = 0;
    let fde = 0;
    result.agents.forEach((agent, index) => {
      const last = scene.agents[index].positions.filter(Boolean).slice(-1);
      path([...last, ...agent.predicted], "predicted", colour, { "data-model": result.model, "data-agent": agent.id });
      if (scene.future) {
        const truth = scene.future[index];
        const errors = agent.predicted.map((p, t) => Math.hypot(p[0] - truth[t][0], p[1] - truth[t][1]));
        ade += errors.reduce((a, b) => a + b, 0) / errors.length;
        fde += errors[errors.length - 1];
      }
    });
    const row = rows.insertRow();
    row.insertCell().innerHTML = `<span class="swatch" style="background:${colour}"></span>${result.model}`;
    row.insertCell().textContent = scene.future ? (ade / result.agents.length).toFixed(3) : "—";
    row.insertCell().textContent = scene.future ? (fde / result.agents.length).toFixed(3) : "—";
  });
}

// A bar of a round length (1, 2 or 5 × 10^k units) near 80 px, bottom left.
function scaleBar(svg, unitsPerPixel, unit) {
  const target = 80 * unitsPerPixel;
  const power = 10 ** Math.floor(Math.log10(target));
  const length = [1, 2, 5, 10].map((step) => step * power).find((value) => value >= target * 0.6) || power;
  const pixels = length / unitsPerPixel;
  const ns = "http://www.w3.org/2000/svg";
  const line = document.createElementNS(ns, "line");
  Object.entries({ x1: 12, y1: 385, x2: 12 + pixels, y2: 385, stroke: "#000", "stroke-width": 3, class: "scale" }).forEach(
    ([name, value]) => line.setAttribute(name, value),
  );
  const label = document.createElementNS(ns, "text");
  Object.entries({ x: 12, y: 377, "font-size": 12 }).forEach(([name, value]) => label.setAttribute(name, value));
  label.textContent = `${length} ${unit}`.trim();
  svg.append(line, label);
}

// --- jobs -------------------------------------------------------------------------------------

async function refreshJobs() {
  const body = $("#jobs-table tbody");
  $("#jobs-error").textContent = "";
  try {
    const jobs = await api("/v1/jobs?limit=50");
    body.innerHTML = "";
    for (const job of jobs.data) {
      const row = body.insertRow();
      row.dataset.job = job.id;
      const link = document.createElement("a");
      link.href = "#jobs";
      link.textContent = job.id.slice(0, 8);
      link.addEventListener("click", async (event) => {
        event.preventDefault();
        const detail = $("#job-detail");
        detail.textContent = JSON.stringify(await api(`/v1/jobs/${job.id}`), null, 2);
        detail.hidden = false;
      });
      row.insertCell().append(link);
      row.insertCell().textContent = job.type;
      const status = row.insertCell();
      status.textContent = job.status;
      status.className = "status";
      row.insertCell().textContent = `${Math.round(100 * (job.progress.fraction || 0))}%`;
      row.insertCell().textContent = new Date(job.created_at).toLocaleString();
      const actions = row.insertCell();
      if (job.status === "queued" || job.status === "running") {
        const cancel = document.createElement("button");
        cancel.type = "button";
        cancel.textContent = "Cancel";
        cancel.setAttribute("aria-label", `Cancel job ${job.id}`);
        cancel.addEventListener("click", async () => {
          try {
            await api(`/v1/jobs/${job.id}/cancel`, { method: "POST" });
          } catch (error) {
            $("#jobs-error").textContent = error.message;
          }
          setTimeout(refreshJobs, 300);
        });
        actions.append(cancel);
      }
    }
  } catch (error) {
    $("#jobs-error").textContent = error.message;
  }
}

// --- wiring -----------------------------------------------------------------------------------

document.addEventListener("DOMContentLoaded", () => {
  setUpKey();
  $$(".tab").forEach((tab) => tab.addEventListener("click", () => show(tab.dataset.page)));
  const start = (location.hash || "#forest").slice(1);
  show($(`.tab[data-page="${start}"]`) ? start : "forest");
  $$('#forest-upload input[name="source"]').forEach((radio) =>
    radio.addEventListener("change", () =>
      $$("#forest-upload [data-source]").forEach((box) => (box.hidden = box.dataset.source !== radio.value)),
    ),
  );
  $$('#trajectory-form input[name="scene-source"]').forEach((radio) =>
    radio.addEventListener("change", () =>
      $$("#trajectory-form [data-scene]").forEach((box) => (box.hidden = box.dataset.scene !== radio.value)),
    ),
  );
  $("#forest-upload").addEventListener("submit", uploadForest);
  $("#forest-solve").addEventListener("submit", solveForest);
  $("#forest-algorithm").addEventListener("change", togglePolicy);
  $("#coverage-canvas").addEventListener("click", addCorner);
  $("#coverage-clear").addEventListener("click", () => {
    outline = [];
    coverageBoundary = null;
    drawOutline();
  });
  $("#coverage-geojson").addEventListener("change", async (event) => {
    const file = event.target.files[0];
    if (!file) return;
    const geojson = JSON.parse(await file.text());
    coverageBoundary = geojson.type === "Feature" ? geojson.geometry : geojson;
  });
  $("#coverage-form").addEventListener("submit", solveCoverage);
  $('#coverage-form select[name="mode"]').addEventListener("change", (event) => {
    $("#coverage-lumberjacks").hidden = event.target.value !== "adversarial";
  });
  $("#trajectory-form").addEventListener("submit", predict);
  $("#jobs-refresh").addEventListener("click", refreshJobs);
  drawOutline();
  loadChoices();
  loadScenes();
  setInterval(() => !$("#page-jobs").hidden && refreshJobs(), 3000);
});
