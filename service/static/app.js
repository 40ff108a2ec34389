// The page: files, a parameter form made from the service's OpenAPI schema, jobs with their
// progress, and the 3-D view of a result. Plain ES modules, no build step: common.js, form.js
// (files, parameters, estimate, submit), jobs.js and view.js; this module wires them up.
import { $, state } from './common.js';
import { estimate, loadSchema, renderFiles, scheduleEstimate, setFiles, submit } from './form.js';
import { loadJobs } from './jobs.js';
import { fillControls, paint } from './view.js';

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
