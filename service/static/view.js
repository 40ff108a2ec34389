// The 3-D view of a result: its layers (R² per scale and signal), colour range, glyphs and
// feature lines.
import { VIRIDIS } from './colormap.js';
import { $, api, fmt, line, state } from './common.js';
import { parsePly } from './ply.js';
import { THREE, Viewer, linear } from './viewer.js';

// -- the view ------------------------------------------------------------------------------

export async function showResult(job, entry) {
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

export function fillControls() {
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

export async function paint() {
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

const LINEAR = Float32Array.from(VIRIDIS, linear);
