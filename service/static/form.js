// Files chosen or dropped, the parameter form made from the service's OpenAPI schema, the
// estimate and the submission of a job.
import { $, MESHES, Problem, api, bare, state, suffix } from './common.js';
import { remember, track } from './jobs.js';

// -- files ---------------------------------------------------------------------------------

/** Files chosen (``replace``: the chooser's new choice replaces the list) or dropped (added). */
export function setFiles(list, replace = false) {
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

export function renderFiles() {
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

export async function loadSchema() {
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

export function scheduleEstimate() {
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

export async function estimate() {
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

export async function submit(event) {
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
