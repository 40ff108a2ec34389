// What every part of the page shares: the element lookup, the API call and its problems,
// the page's state and small formatters.

export const $ = (id) => document.getElementById(id);
export const MESHES = ['.ply', '.obj', '.stl', '.off', '.xyz', '.pts'];
export const STAGES = { load: [0, 5], clean: [5, 10], filter: [10, 92], save: [92, 100] };
export const STORE = 'mahf-jobs';
export const state = { files: [], schema: null, missing: [], viewer: null, result: null };

export class Problem extends Error {
  constructor(status, detail) { super(detail); this.status = status; }
}

export async function api(path, options = {}) {
  const response = await fetch(path, options);
  if (!response.ok) {
    let detail = `${response.status} ${response.statusText}`;
    try { detail = (await response.json()).detail || detail; } catch { /* not JSON */ }
    throw new Problem(response.status, detail);
  }
  return response;
}

export const suffix = (name) => { const i = name.lastIndexOf('.'); return i > 0 ? name.slice(i).toLowerCase() : ''; };
export const bare = (raw) => raw.trim().replace(/^["']|["']$/g, '').replace(/\\/g, '/').split('/').pop();

export const line = (text) => { const span = document.createElement('span'); span.textContent = text; return span; };
export const fmt = (x) => (Math.abs(x) >= 1e4 || (Math.abs(x) < 1e-3 && x !== 0) ? x.toExponential(2) : x.toPrecision(3));
