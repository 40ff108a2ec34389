// The jobs this browser submitted (remembered in localStorage), their progress and links.
import { $, STAGES, STORE, api, state } from './common.js';
import { showResult } from './view.js';

// -- jobs ----------------------------------------------------------------------------------

function remembered() {
  try { return JSON.parse(localStorage.getItem(STORE) || '[]'); } catch { return []; }
}

export function remember(entry) {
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

export async function track(job) {
  renderJob(job);
  while (['queued', 'running'].includes(job.state)) {
    await new Promise((resolve) => setTimeout(resolve, 400));
    try { job = await (await api(`/v1/jobs/${job.job_id}`)).json(); }
    catch (error) { items.get(job.job_id).status.textContent = error.message; return; }
    renderJob(job);
  }
  if (job.state === 'done' && !state.result) showResult(job, items.get(job.job_id).entry);
}

export async function loadJobs() {
  const ids = remembered().map((e) => e.id);
  if (!ids.length) return;
  const jobs = await (await api(`/v1/jobs?ids=${ids.join(',')}`)).json();
  for (const job of [...jobs].reverse()) track(job);
}
