// The page: files, a parameter form made from the service's OpenAPI schema, jobs with their
// progress, and the 3-D view of a result. Plain ES modules, no build step.
import { parsePly } from './ply.js';
import { Viewer, linear, THREE } from './viewer.js';
import { VIRIDIS } from './colormap.js';

const $ = (id) => document.getElementById(id);
const MESHES = ['.ply', '.obj', '.stl', '.off', '.xyz', '.pts'];
const STAGES = { load: [0, 5], clean: [5, 10], filter: [10, 92], save: [92, 100] };
const STORE = 'mahf-jobs';
const state = { files: [], schema: null, missing: [], viewer: null, result: null };

class Problem extends Error {
  constructor(status, detail) { super(detail); this.status = status; }
}

async function api(path, options = {}) {
  const response = await fetch(path, options);
  if (!response.ok) {
    let detail = `${response.status} ${response.statusText}`;
    try { detail = (await response.json()).detail || detail; } catch { /* not JSON */ }
    throw new Problem(response.status, detail);
  }
  return response;
}

const suffix = (name) => { const i = name.lastIndexOf('.'); return i > 0 ? name.slice(i).toLowerCase() : ''; };
const bare = (raw) => raw.trim().replace(/^["']|["']$/g, '').replace(/\\/g, '/').split('/').pop();

// -- files ---------------------------------------------------------------------------------

/** Files chosen (``replace``: the chooser's new choice replaces the list) or dropped (added). */
function setFiles(list, replace = false) {
  if (replace) state.files = [];
  const byName = new Map(state.files.map((f) => [f.name, f]));
  for (const file of list) byName.set(file.name, file);
  state.files = [...byName.values()];
  // a textured mesh: also an OBJ with its texture to download, unless the user chose a format
  const format = $('param-format');
  if (format && !format.dataset.touched && textureFile()) format.value = 'obj';
  renderFiles();
  checkTextures().then(() => { renderFiles(); scheduleEstimate(); });
}

function renderFiles() {
  const ul = $('file-list');
  ul.replaceChildren(...state.files.map((file) => {
    const li = document.createElement('li');
    li.textContent = `${file.name} (${(file.size / 1024).toFixed(0)} KiB) `;
    const remove = document.createElement('button');
    remove.type = 'button';
    remove.textContent = 'remove';
    remove.setAttribute('aria-label', `remove ${file.name}`);
    remove.onclick = () => { state.files = state.files.filter((f) => f !== file); renderFiles(); checkTextures().then(renderFiles); };
    li.append(remove);
    return li;
  }));
  const meshes = state.files.filter((f) => MESHES.includes(suffix(f.name)) || suffix(f.name) === '.zip');
  let message = '';
  if (state.files.length && !meshes.length) message = 'Add a mesh or point cloud (' + MESHES.join(', ') + ') or a zip.';
  else if (state.missing.length) message = state.missing.join(' ');
  $('files-error').textContent = message;
  $('files').setAttribute('aria-invalid', message ? 'true' : 'false');
  const ready = meshes.length > 0 && !state.missing.length;
  $('run').disabled = !ready;
  $('estimate').disabled = !ready;
  $('clear-files').hidden = !state.files.length;
  // what stops a run is said beside the Run button too, which stays in view
  $('run-error').textContent = message;
}

/** Name the textures an OBJ's MTL or a PLY's header asks for that are not among the files. */
async function checkTextures() {
  const names = new Map(state.files.map((f) => [f.name.toLowerCase(), f]));
  const missing = [];
  const need = (name, who) => {
    if (name && !names.has(name.toLowerCase())) missing.push(`${who} names '${name}', which is not among the files: add it.`);
  };
  for (const file of state.files) {
    if (suffix(file.name) === '.obj') {
      const text = await file.slice(0, 4 << 20).text();
      for (const match of text.matchAll(/^[ \t]*mtllib[ \t]+(.+?)[ \t]*\r?$/gim)) {
        const whole = bare(match[1]);
        const words = match[1].trim().split(/\s+/);
        const libraries = names.has(whole.toLowerCase()) || words.some((w) => suffix(w) !== '.mtl') ? [whole] : words.map(bare);
        for (const library of libraries) {
          const mtl = names.get(library.toLowerCase());
          if (!mtl) { need(library, file.name); continue; }
          const body = await mtl.text();
          for (const m of body.matchAll(/^[ \t]*map_Kd[ \t]+(.+?)[ \t]*\r?$/gim)) need(bare(mapFile(m[1])), mtl.name);
        }
      }
    } else if (suffix(file.name) === '.ply') {
      const head = await file.slice(0, 65536).text();
      const end = head.indexOf('end_header');
      for (const m of head.slice(0, end < 0 ? 0 : end).matchAll(/^comment[ \t]+TextureFile[ \t]+(.+?)[ \t]*\r?$/gim)) need(bare(m[1]), file.name);
    }
  }
  state.missing = missing;
}

/** The file of an MTL map statement: what follows its options (-o 0 0 0, -clamp on, …). */
function mapFile(rest) {
  const options = { '-blendu': 1, '-blendv': 1, '-bm': 1, '-boost': 1, '-cc': 1, '-clamp': 1,
    '-imfchan': 1, '-mm': 2, '-o': 3, '-s': 3, '-t': 3, '-texres': 1, '-type': 1 };
  const words = rest.trim().split(/(\s+)/);
  let at = 0;
  const next = () => { at += 2; };
  while (at < words.length && options[words[at].toLowerCase()] !== undefined) {
    const most = options[words[at].toLowerCase()];
    next();
    for (let taken = 0; taken < most && at < words.length - 2 && /^([+-]?[\d.]+([eE][+-]?\d+)?|on|off)$/i.test(words[at]); taken++) next();
  }
  return words.slice(at).join('');
}

// -- parameters from the schema ------------------------------------------------------------

async function loadSchema() {
  const openapi = await (await api('/openapi.json')).json();
  const body = openapi.paths['/v1/jobs'].post.requestBody.content['multipart/form-data'].schema;
  state.schema = body.properties.params;
  buildForm(state.schema);
}

function fieldKind(spec) {
  const options = spec.anyOf ? spec.anyOf.filter((s) => s.type !== 'null') : [spec];
  const main = options[0] || {};
  if (main.enum) return { kind: 'enum', values: main.enum };
  if (main.type === 'boolean') return { kind: 'bool' };
  if (main.type === 'array') return { kind: 'numbers', item: main.items || {} };
  if (main.type === 'integer' || main.type === 'number') return { kind: 'number', integer: main.type === 'integer', spec: main };
  return { kind: 'text', spec: main, nullable: options.length < (spec.anyOf || []).length };
}

// shown first; every other parameter of the schema goes under "More parameters"
const MAIN = ['signal', 't', 't_unit', 'k', 'filter', 'variant', 'format'];

function buildForm(schema) {
  const fields = $('fields');
  const more = document.createElement('details');
  const summary = document.createElement('summary');
  summary.textContent = 'More parameters';
  more.append(summary);
  fields.replaceChildren();
  for (const [name, spec] of Object.entries(schema.properties)) {
    const kind = fieldKind(spec);
    const row = document.createElement('div');
    row.className = 'field';
    const label = document.createElement('label');
    label.htmlFor = `param-${name}`;
    label.textContent = name.replace(/_/g, ' ');
    let input;
    if (kind.kind === 'enum') {
      input = document.createElement('select');
      for (const value of kind.values) input.append(new Option(value, value));
      input.value = spec.default;
    } else if (kind.kind === 'bool') {
      input = document.createElement('input');
      input.type = 'checkbox';
      input.checked = Boolean(spec.default);
    } else {
      input = document.createElement('input');
      if (kind.kind === 'number') {
        input.type = 'number';
        input.step = kind.integer ? '1' : 'any';
        if (kind.spec.minimum !== undefined) input.min = kind.spec.minimum;
        if (kind.spec.maximum !== undefined) input.max = kind.spec.maximum;
        input.value = spec.default;
      } else if (kind.kind === 'numbers') {
        input.type = 'text';
        input.inputMode = 'decimal';
        input.value = (spec.default || []).join(' ');
        input.placeholder = 'numbers, e.g. 5 10 30';
      } else {
        input.type = 'text';
        if (kind.spec.pattern) input.pattern = kind.spec.pattern;
        input.value = spec.default ?? '';
        input.placeholder = spec.default == null ? 'automatic' : '';
      }
    }
    input.id = `param-${name}`;
    input.addEventListener('change', () => { input.dataset.touched = 'yes'; });
    input.name = name;
    input.dataset.kind = kind.kind;
    const help = document.createElement('p');
    help.className = 'help';
    help.id = `param-${name}-help`;
    const limits = kind.spec && (kind.spec.minimum !== undefined || kind.spec.maximum !== undefined)
      ? ` (${kind.spec.minimum ?? '…'} to ${kind.spec.maximum ?? '…'})` : '';
    help.textContent = (spec.description || '') + limits;
    const error = document.createElement('p');
    error.className = 'error';
    error.id = `param-${name}-error`;
    input.setAttribute('aria-describedby', `${help.id} ${error.id}`);
    row.append(label, input, help, error);
    (MAIN.includes(name) ? fields : more).append(row);
  }
  fields.append(more);
}

function readParams() {
  const params = {};
  for (const input of $('fields').querySelectorAll('input, select')) {
    const { name } = input;
    const kind = input.dataset.kind;
    if (kind === 'bool') params[name] = input.checked;
    else if (kind === 'number') { if (input.value !== '') params[name] = Number(input.value); }
    else if (kind === 'numbers') params[name] = input.value.trim().split(/[\s,;]+/).filter(Boolean).map(Number);
    else if (input.value !== '') params[name] = input.value;
  }
  return params;
}

function clearErrors() {
  for (const node of document.querySelectorAll('.field .error')) node.textContent = '';
  for (const node of $('fields').querySelectorAll('[aria-invalid]')) node.removeAttribute('aria-invalid');
  $('params-error').textContent = '';
  $('files-error').textContent = '';
  $('run-error').textContent = '';
}

/** Show a problem next to what caused it: a parameter's field, else the files. */
function showProblem(error) {
  const detail = error instanceof Problem ? error.message : `the service could not be reached (${error.message})`;
  const field = /^params\.([a-z_]+)/.exec(detail) || (/\bt must\b|\bevery t\b/.test(detail) ? [null, 't'] : null);
  if (field && $(`param-${field[1]}`)) {
    const details = $(`param-${field[1]}`).closest('details');
    if (details) details.open = true;
    $(`param-${field[1]}-error`).textContent = detail;
    $(`param-${field[1]}`).setAttribute('aria-invalid', 'true');
    $(`param-${field[1]}`).focus();
  } else if (error instanceof Problem && [400, 408, 413, 415].includes(error.status)) {
    $('files-error').textContent = detail;
  } else {
    $('params-error').textContent = detail;
  }
  // and beside the Run button, in view, whatever its cause's place
  $('run-error').textContent = detail;
}

function formData() {
  const data = new FormData();
  for (const file of state.files) data.append('files', file, file.name);
  data.append('params', JSON.stringify(readParams()));
  return data;
}

// small uploads are estimated as they change (debounced); large ones on request
const AUTO_ESTIMATE_BYTES = 20 << 20;
let estimateTimer = null;

function scheduleEstimate() {
  clearTimeout(estimateTimer);
  const bytes = state.files.reduce((sum, f) => sum + f.size, 0);
  if ($('estimate').disabled || !bytes) return;
  if (bytes > AUTO_ESTIMATE_BYTES) {
    $('estimate-out').textContent = 'Estimate the cost before running: this upload is large.';
    return;
  }
  estimateTimer = setTimeout(estimate, 800);
}

let estimateTicket = 0;

async function estimate() {
  clearErrors();
  const out = $('estimate-out');
  out.textContent = 'Estimating…';
  const ticket = ++estimateTicket; // a later estimate wins over an earlier one still running
  try {
    const answer = await (await api('/v1/estimate', { method: 'POST', body: formData() })).json();
    if (ticket !== estimateTicket) return;
    const parts = [`${answer.vertices} vertices: ${answer.summary}.`];
    if (answer.refusal) parts.push(`The service would refuse it: ${answer.refusal}.`);
    for (const warning of answer.warnings) parts.push(`Note: ${warning}.`);
    out.textContent = parts.join(' ');
  } catch (error) {
    if (ticket !== estimateTicket) return;
    out.textContent = '';
    showProblem(error);
  }
}

async function submit(event) {
  event.preventDefault();
  clearErrors();
  $('run').disabled = true;
  try {
    const job = await (await api('/v1/jobs', { method: 'POST', body: formData() })).json();
    const mesh = state.files.find((f) => MESHES.includes(suffix(f.name)) || suffix(f.name) === '.zip');
    remember({ id: job.job_id, name: mesh ? mesh.name : 'mesh', texture: textureFile() ? textureFile().name : null });
    state.latest = job.job_id;
    track(job);
  } catch (error) {
    showProblem(error);
  } finally {
    $('run').disabled = false;
  }
}

function textureFile() {
  return state.files.find((f) => ['.png', '.jpg', '.jpeg', '.bmp', '.webp'].includes(suffix(f.name)));
}

// -- jobs ----------------------------------------------------------------------------------

function remembered() {
  try { return JSON.parse(localStorage.getItem(STORE) || '[]'); } catch { return []; }
}

function remember(entry) {
  const list = [entry, ...remembered().filter((e) => e.id !== entry.id)].slice(0, 20);
  localStorage.setItem(STORE, JSON.stringify(list));
}

const items = new Map(); // job id -> its list item

function jobItem(id) {
  if (items.has(id)) return items.get(id);
  const entry = remembered().find((e) => e.id === id) || { id, name: 'mesh' };
  const li = document.createElement('li');
  li.dataset.job = id;
  const row = document.createElement('div');
  row.className = 'row';
  const title = document.createElement('strong');
  title.textContent = entry.name;
  const status = document.createElement('span');
  status.className = 'status';
  const bar = document.createElement('progress');
  bar.max = 100;
  bar.value = 0;
  bar.setAttribute('aria-label', `progress of ${entry.name}`);
  const actions = document.createElement('div');
  actions.className = 'row';
  row.append(title, status);
  li.append(row, bar, actions);
  $('job-list').prepend(li);
  const item = { li, status, bar, actions, entry };
  items.set(id, item);
  return item;
}

/** The latest job's state beside the Run button (the jobs list may be out of view). */
function renderLatest(job, percent) {
  if (state.latest !== job.job_id) return;
  const entry = items.get(job.job_id).entry;
  $('latest').hidden = false;
  $('latest-text').textContent = `${entry.name}: ` + (job.state === 'running'
    ? `${job.stage || 'starting'} ${Math.round(100 * (job.progress || 0))}%`
    : job.state === 'failed' ? `failed: ${job.error}` : job.state);
  $('latest-bar').value = percent;
  $('latest-bar').hidden = !['queued', 'running'].includes(job.state);
}

function renderJob(job) {
  const item = jobItem(job.job_id);
  const [low, high] = STAGES[job.stage] || [0, 100];
  const percent = job.state === 'done' ? 100 : low + (high - low) * (job.progress || 0);
  item.bar.value = percent;
  item.bar.hidden = !['queued', 'running'].includes(job.state);
  item.status.textContent = job.state === 'running' ? `${job.stage || 'starting'} ${Math.round(100 * (job.progress || 0))}%`
    : job.state === 'failed' ? `failed: ${job.error}` : job.state;
  item.li.dataset.state = job.state;
  renderLatest(job, percent);
  // the buttons change with the kind of state only: rebuilt on every poll, a focused Cancel
  // would lose the keyboard's focus
  const active = ['queued', 'running'].includes(job.state);
  const kind = active ? 'active' : job.state;
  if (item.kind === kind) return;
  item.kind = kind;
  const buttons = [];
  if (active) {
    const cancel = document.createElement('button');
    cancel.type = 'button';
    cancel.textContent = 'Cancel';
    cancel.setAttribute('aria-label', `cancel ${item.entry.name}`);
    cancel.onclick = async () => {
      try { renderJob(await (await api(`/v1/jobs/${job.job_id}`, { method: 'DELETE' })).json()); }
      catch (error) { item.status.textContent = error.message; }
    };
    buttons.push(cancel);
  }
  if (job.state === 'done') {
    const view = document.createElement('button');
    view.type = 'button';
    view.textContent = 'View';
    view.setAttribute('aria-label', `view ${item.entry.name}`);
    view.onclick = () => showResult(job, item.entry);
    buttons.push(view, link(`/v1/jobs/${job.job_id}/result?format=ply`, 'Download PLY'));
    if (job.figures && job.figures.lines_file) buttons.push(link(`/v1/jobs/${job.job_id}/result?format=lines`, 'Download feature lines'));
    const format = job.format;
    if (job.result && format && format !== 'ply') {
      buttons.push(link(job.result, format === 'obj' ? 'Download OBJ + texture (zip)' : `Download ${format.toUpperCase()}`));
    }
  }
  item.actions.replaceChildren(...buttons);
}

function link(href, text) {
  const a = document.createElement('a');
  a.href = href;
  a.textContent = text;
  a.setAttribute('download', '');
  return a;
}

async function track(job) {
  renderJob(job);
  while (['queued', 'running'].includes(job.state)) {
    await new Promise((resolve) => setTimeout(resolve, 400));
    try { job = await (await api(`/v1/jobs/${job.job_id}`)).json(); }
    catch (error) { items.get(job.job_id).status.textContent = error.message; return; }
    renderJob(job);
  }
  if (job.state === 'done' && !state.result) showResult(job, items.get(job.job_id).entry);
}

async function loadJobs() {
  const ids = remembered().map((e) => e.id);
  if (!ids.length) return;
  const jobs = await (await api(`/v1/jobs?ids=${ids.join(',')}`)).json();
  for (const job of [...jobs].reverse()) track(job);
}

// -- the view ------------------------------------------------------------------------------

async function showResult(job, entry) {
  $('view-status').textContent = `Loading the result of ${entry.name}…`;
  try {
    const buffer = await (await api(`/v1/jobs/${job.job_id}/result?format=ply`)).arrayBuffer();
    const ply = parsePly(buffer);
    const p = ply.properties;
    const n = ply.vertexCount;
    const positions = new Float32Array(3 * n);
    const normals = p.nx ? new Float32Array(3 * n) : null;
    for (let i = 0; i < n; i++) {
      positions[3 * i] = p.x[i]; positions[3 * i + 1] = p.y[i]; positions[3 * i + 2] = p.z[i];
      if (normals) { normals[3 * i] = p.nx[i]; normals[3 * i + 1] = p.ny[i]; normals[3 * i + 2] = p.nz[i]; }
    }
    state.viewer = state.viewer || new Viewer($('canvas'));
    state.viewer.show({ positions, normals, faces: ply.faces && ply.faces.length ? ply.faces : null,
                        spacing: job.figures.h ?? job.figures.mean_edge_length });
    state.result = { job, entry, ply, layers: layers(ply, job.figures), lines: null };
    if (job.figures.lines_file) {
      const lines = parsePly(await (await api(`/v1/jobs/${job.job_id}/result?format=lines`)).arrayBuffer());
      const lp = lines.properties;
      const xyz = new Float32Array(3 * lines.vertexCount);
      for (let i = 0; i < lines.vertexCount; i++) { xyz[3 * i] = lp.x[i]; xyz[3 * i + 1] = lp.y[i]; xyz[3 * i + 2] = lp.z[i]; }
      state.result.lines = { positions: xyz, edges: lines.edges };
    }
    fillControls();
    $('view-name').textContent = `— ${entry.name}`;
    const triangles = ply.faces ? ply.faces.length / 3 : 0;
    $('view-status').textContent = `${n} vertices${triangles ? `, ${triangles} triangles` : ' (point cloud)'}; signal ${job.figures.signal}.`;
    paint();
  } catch (error) {
    $('view-status').textContent = `The result could not be shown: ${error.message}`;
  }
}

/** What can be shown, by scale label: the run's R² (or w²), and R² per signal. */
function layers(ply, figures) {
  const p = ply.properties;
  const out = new Map();
  for (const name of Object.keys(p)) {
    const m = /^([A-Za-z_]\w*?)_(r2|w2)_(t[\w]+)$/.exec(name);
    if (!m) continue;
    const [, prefix, what, scale] = m;
    const entries = out.get(scale) || [];
    entries.push({ key: name, label: what === 'r2' ? `R² of ${figures.signal} (as run)` : `w² of ${figures.signal} (MHW)`, values: p[name] });
    const square = (names) => {
      if (!names.every((k) => p[k])) return null;
      const v = new Float32Array(ply.vertexCount);
      for (const k of names) for (let i = 0; i < v.length; i++) v[i] += p[k][i] * p[k][i];
      return v;
    };
    const lum = square([`${prefix}_re_luminance_${scale}`, `${prefix}_im_luminance_${scale}`]);
    const nrm = square(['x', 'y', 'z'].flatMap((c) => [`${prefix}_re_normals_${c}_${scale}`, `${prefix}_im_normals_${c}_${scale}`]));
    if (lum && nrm) {
      entries.push({ key: `${scale}-lum`, label: 'R²_L of the luminance', values: lum });
      entries.push({ key: `${scale}-nrm`, label: 'R²_N of the normals', values: nrm });
    }
    if (p[`${prefix}_feature`]) {
      entries.push({ key: `${scale}-features`, label: 'sharp features (labels)', values: p[`${prefix}_feature`] });
    }
    const d = ['x', 'y', 'z'].map((c) => p[`${prefix}_dir_${c}_${scale}`]);
    entries.directions = d.every(Boolean) ? d : null;
    out.set(scale, entries);
  }
  return out;
}

function fillControls() {
  const { layers: all, ply, entry } = state.result;
  const scale = $('scale');
  const previous = scale.value;
  const value = (s) => Number(s.slice(1).replace('p', '.').replace('m', '-'));
  const scales = [...all.keys()].sort((a, b) => value(a) - value(b));
  scale.replaceChildren(...scales.map((s) => new Option(`t = ${value(s)}`, s)));
  if ([...all.keys()].includes(previous)) scale.value = previous;
  const signal = $('signal');
  const options = all.get(scale.value).map((l) => new Option(l.label, l.key));
  const texture = state.files.find((f) => f.name === entry.texture) || null;
  if (ply.texcoords && texture) options.push(new Option('the original texture', 'texture'));
  signal.replaceChildren(...options);
  $('glyphs').disabled = !all.get(scale.value).directions;
  $('lines').disabled = !state.result.lines;
  $('lines').checked = Boolean(state.result.lines);
}

function percentile(sorted, q) {
  if (!sorted.length) return 0;
  const at = (sorted.length - 1) * q / 100;
  const lo = Math.floor(at);
  const hi = Math.min(sorted.length - 1, lo + 1);
  return sorted[lo] + (sorted[hi] - sorted[lo]) * (at - lo);
}

async function paint() {
  if (!state.result) return;
  const { layers: all, ply, entry } = state.result;
  const entries = all.get($('scale').value);
  const key = $('signal').value;
  if (key === 'texture') {
    const file = state.files.find((f) => f.name === entry.texture);
    const texture = new THREE.Texture(await createImageBitmap(file, { imageOrientation: 'flipY' }));
    texture.colorSpace = THREE.SRGBColorSpace;
    texture.needsUpdate = true;
    state.viewer.useTexture(texture, ply.texcoords);
    $('legend').hidden = true;
    return;
  }
  const layer = entries.find((l) => l.key === key) || entries[0];
  const values = layer.values;
  const sorted = Float32Array.from(values).sort();
  let lowP = Number($('low').value);
  let highP = Number($('high').value);
  if (!(highP > lowP)) { lowP = 0; highP = 100; }
  const low = percentile(sorted, lowP);
  let high = percentile(sorted, highP);
  if (!(high > low)) high = low + 1e-12;
  const rgb = new Float32Array(3 * values.length);
  for (let i = 0; i < values.length; i++) {
    const at = Math.round(255 * Math.min(1, Math.max(0, (values[i] - low) / (high - low))));
    rgb[3 * i] = LINEAR[3 * at]; rgb[3 * i + 1] = LINEAR[3 * at + 1]; rgb[3 * i + 2] = LINEAR[3 * at + 2];
  }
  state.viewer.setColors(rgb);
  const glyphs = $('glyphs').checked && entries.directions;
  if (glyphs) {
    const [dx, dy, dz] = entries.directions;
    const d = new Float32Array(3 * values.length);
    for (let i = 0; i < values.length; i++) { d[3 * i] = dx[i]; d[3 * i + 1] = dy[i]; d[3 * i + 2] = dz[i]; }
    const figures = state.result.job.figures;
    state.viewer.setGlyphs(d, 1.5 * (figures.h ?? figures.mean_edge_length));
  } else state.viewer.setGlyphs(null, 0);
  const lines = $('lines').checked && state.result.lines;
  state.viewer.setLines(lines ? lines.positions : null, lines ? lines.edges : null);
  legend(layer.label, sorted, low, high, lowP, highP);
}

function legend(label, sorted, low, high, lowP, highP) {
  $('legend').hidden = false;
  const bar = $('legend-bar');
  const context = bar.getContext('2d');
  for (let y = 0; y < bar.height; y++) {
    const at = Math.round(255 * (1 - y / (bar.height - 1)));
    context.fillStyle = `rgb(${VIRIDIS[3 * at]},${VIRIDIS[3 * at + 1]},${VIRIDIS[3 * at + 2]})`;
    context.fillRect(0, y, bar.width, 1);
  }
  const max = sorted[sorted.length - 1];
  const min = sorted[0];
  const above = max > high ? ` ▲ clipped: values up to ${fmt(max)}` : '';
  const below = min < low ? ` ▼ clipped: values down to ${fmt(min)}` : '';
  $('legend-text').replaceChildren(
    line(`${fmt(high)} at percentile ${highP}${above}`),
    line(label),
    line(`${fmt(low)} at percentile ${lowP}${below}`));
}

const line = (text) => { const span = document.createElement('span'); span.textContent = text; return span; };
const fmt = (x) => (Math.abs(x) >= 1e4 || (Math.abs(x) < 1e-3 && x !== 0) ? x.toExponential(2) : x.toPrecision(3));
const LINEAR = Float32Array.from(VIRIDIS, linear);

// -- start ---------------------------------------------------------------------------------

function start() {
  const drop = $('drop');
  drop.addEventListener('dragover', (e) => { e.preventDefault(); drop.classList.add('over'); });
  drop.addEventListener('dragleave', () => drop.classList.remove('over'));
  drop.addEventListener('drop', (e) => { e.preventDefault(); drop.classList.remove('over'); setFiles(e.dataTransfer.files); });
  // a new choice replaces the files; a drop adds to them; Clear empties the list
  $('files').addEventListener('change', (e) => { setFiles(e.target.files, true); e.target.value = ''; });
  $('clear-files').addEventListener('click', () => { state.files = []; state.missing = []; renderFiles(); $('estimate-out').textContent = ''; });
  $('params-form').addEventListener('submit', submit);
  $('fields').addEventListener('change', scheduleEstimate);
  $('estimate').addEventListener('click', estimate);
  $('scale').addEventListener('change', () => { fillControls(); paint(); });
  for (const id of ['signal', 'low', 'high', 'glyphs', 'lines']) $(id).addEventListener('change', paint);
  renderFiles();
  loadSchema().catch((error) => { $('fields').textContent = `The parameters could not be read: ${error.message}`; });
  loadJobs().catch(() => { /* ids the service no longer has */ });
  window.mahf = state; // for the tests and the curious
}

start();
