// The wavediff UI: forms for the job types, live progress, a 3-D view, downloads, and a gallery of this
// browser's jobs (localStorage). Everything goes through the public API (api.js).
import { Api, ApiError, isFinished } from './api.js';
import { MIME_TYPES, convertGlb } from './convert.js';
import { ShapeViewer } from './viewer.js';

const $ = (selector, root = document) => root.querySelector(selector);
const GALLERY_KEY = 'wavediff.jobs';
const KEY_KEY = 'wavediff.apiKey';
const GALLERY_SIZE = 60;
const DOWNLOADS = ['glb', 'obj', 'ply', 'stl']; // a format the worker did not store is converted from the GLB
const AXES = ['x', 'y', 'z'];
const PART_TABS = new Set(['part-replace', 'part-regenerate']);

const state = {
  api: new Api(localStorage.getItem(KEY_KEY) || ''),
  models: [],
  model: null,
  tab: 'generate',
  watch: null, // AbortController of the job being followed
  jobId: null,
  viewer: null,
};

// --- errors and status -------------------------------------------------------------------------------

function showError(err) {
  const box = $('#error');
  let text = String(err instanceof ApiError ? err : err?.message || err);
  if (err instanceof ApiError && err.status === 401) text += '\nThis server needs an API key: enter it at the top.';
  box.textContent = text;
  box.hidden = false;
}

function clearError() { $('#error').hidden = true; $('#error').textContent = ''; }

// --- models and samplers -----------------------------------------------------------------------------

async function loadModels() {
  try {
    const listing = await state.api.models();
    state.models = listing.models;
    const select = $('#model');
    select.replaceChildren(...listing.models.map((m) => new Option(
      `${m.name}${m.version ? ` v${m.version}` : ''}`, m.name, false, m.name === (state.model || listing.default))));
    if (!listing.models.length) showError('This deployment has no model yet: start a worker.');
    selectModel(select.value || null);
  } catch (err) { showError(err); }
}

function card() { return state.models.find((m) => m.name === state.model) || null; }

function selectModel(name) {
  state.model = name;
  const m = card();
  $('#model-info').textContent = m
    ? `${m.category}, ${m.resolution}³, ${m.workers} worker${m.workers === 1 ? '' : 's'}${m.has_encoder ? '' : ', no encoder'}`
    : '';
  for (const select of document.querySelectorAll('select.sampler')) {
    const options = [new Option(m ? `model default (${m.default_sampler}, ${m.default_steps} steps)` : 'model default', '')];
    for (const s of m?.samplers || []) options.push(new Option(s, s));
    select.replaceChildren(...options);
  }
  updateStepsHint();
  refreshSources();
}

function updateStepsHint() {
  const m = card();
  const sampler = $('#form-generate select.sampler').value;
  $('#form-generate input.steps').placeholder = m ? `${m.sampler_steps[sampler || m.default_sampler] ?? ''} (default)` : '';
}

// --- gallery (localStorage) --------------------------------------------------------------------------

function gallery() {
  try { return JSON.parse(localStorage.getItem(GALLERY_KEY) || '[]'); } catch { return []; }
}

function remember(info) {
  const entry = {
    id: info.id, type: info.type, model: info.model, status: info.status, created: info.created_at,
    results: (info.results || []).map((r) => ({ index: r.index, handle: r.handle, seed: r.seed, alpha: r.alpha })),
  };
  const jobs = gallery().filter((j) => j.id !== info.id);
  jobs.push(entry);
  localStorage.setItem(GALLERY_KEY, JSON.stringify(jobs.slice(-GALLERY_SIZE)));
  renderGallery();
  refreshSources();
}

function renderGallery() {
  const list = $('#gallery');
  list.replaceChildren(...gallery().slice().reverse().map((job) => {
    const li = document.createElement('li');
    const when = new Date(job.created * 1000).toLocaleTimeString();
    const shapes = job.results.length ? `, ${job.results.length} shape${job.results.length === 1 ? '' : 's'}` : '';
    li.textContent = `${when} ${job.type} on ${job.model} — ${job.status}${shapes}`;
    li.dataset.job = job.id;
    li.title = job.id;
    li.addEventListener('click', () => openJob(job.id));
    return li;
  }));
}

async function openJob(id) {
  clearError();
  try {
    const info = await state.api.job(id);
    follow(id, info);
  } catch (err) {
    if (err instanceof ApiError && err.status === 404) {
      localStorage.setItem(GALLERY_KEY, JSON.stringify(gallery().filter((j) => j.id !== id)));
      renderGallery();
      refreshSources();
    }
    showError(err);
  }
}

// --- shape sources (manipulation inputs) -------------------------------------------------------------

function handles() {
  const out = [];
  for (const job of gallery().slice().reverse()) {
    if (job.status !== 'succeeded' || job.model !== state.model) continue;
    for (const r of job.results) {
      if (!r.handle) continue;
      const what = r.seed != null ? `seed ${r.seed}` : r.alpha != null ? `α ${r.alpha}` : `#${r.index}`;
      out.push({ handle: r.handle, label: `${job.type} ${job.id.slice(0, 6)} · ${what}` });
    }
  }
  return out;
}

function refreshSources() {
  const known = handles();
  for (const fieldset of document.querySelectorAll('fieldset.source')) {
    let select = $('select', fieldset);
    let seed = $('input', fieldset);
    if (!select) {
      select = document.createElement('select');
      select.setAttribute('aria-label', `source ${fieldset.dataset.name}`);
      seed = document.createElement('input');
      Object.assign(seed, { type: 'number', min: 0, value: fieldset.dataset.name === 'b' ? 1 : 0 });
      seed.setAttribute('aria-label', `seed of ${fieldset.dataset.name}`);
      const row = document.createElement('label');
      row.append('Shape', select);
      const seedRow = document.createElement('label');
      seedRow.className = 'seed-row';
      seedRow.append('Seed', seed);
      fieldset.append(row, seedRow);
      select.addEventListener('change', () => { select.dataset.chosen = 'yes'; sourceChanged(fieldset); });
    }
    const previous = select.value;
    const options = known.map((h) => new Option(h.label, h.handle));
    options.push(new Option('a generated shape (seed)', 'seed'));
    select.replaceChildren(...options);
    // A choice of the user's stays while it exists; else A is the newest shape, B the one before it, or a seed.
    const fallback = fieldset.dataset.name === 'b' ? known[1]?.handle : known[0]?.handle;
    const kept = (select.dataset.chosen || previous !== 'seed') && [...select.options].some((o) => o.value === previous);
    select.value = kept ? previous : (fallback || 'seed');
    sourceChanged(fieldset);
  }
}

function sourceChanged(fieldset) {
  $('.seed-row', fieldset).hidden = $('select', fieldset).value !== 'seed';
  if (fieldset.dataset.name === 'a' && PART_TABS.has(state.tab) && fieldset.closest('form').dataset.job === state.tab) {
    previewSourceA();
  }
}

function sourceValue(form, name) {
  const fieldset = $(`fieldset.source[data-name=${name}]`, form);
  const value = $('select', fieldset).value;
  return value === 'seed' ? { seed: Number($('input', fieldset).value || 0) } : { handle: value };
}

// The part tabs show their source A under the region box (a seed source has no mesh yet).
async function previewSourceA() {
  const form = $(`#form-${state.tab}`);
  const source = sourceValue(form, 'a');
  ensureViewer()?.setBox(region());
  if (!source.handle) return;
  const [jobId, k] = source.handle.split('.');
  await showShape(`/v1/jobs/${jobId}/results/${k}?format=glb`, source.handle);
}

// --- region box --------------------------------------------------------------------------------------

function buildRegion() {
  const defaults = { min: [-1, -1, -1], max: [1, -0.3, 1] }; // the lower part: a chair's legs
  const container = $('#region-sliders');
  for (const [i, axis] of AXES.entries()) {
    for (const end of ['min', 'max']) {
      const label = document.createElement('label');
      const input = Object.assign(document.createElement('input'),
        { type: 'range', min: -1, max: 1, step: 0.05, value: defaults[end][i], id: `region-${end}-${axis}` });
      input.setAttribute('aria-label', `region ${end} ${axis}`);
      const out = document.createElement('output');
      out.textContent = Number(input.value).toFixed(2);
      input.addEventListener('input', () => {
        keepOrdered(axis, end);
        for (const e of ['min', 'max']) $(`#region-${e}-${axis}`).nextElementSibling.textContent = Number($(`#region-${e}-${axis}`).value).toFixed(2);
        state.viewer?.setBox(region());
      });
      label.append(`${axis} ${end}`, input, out);
      container.append(label);
    }
  }
}

function keepOrdered(axis, moved) {
  const lo = $(`#region-min-${axis}`);
  const hi = $(`#region-max-${axis}`);
  if (Number(lo.value) < Number(hi.value) - 0.049) return;
  if (moved === 'min') hi.value = Math.min(1, Number(lo.value) + 0.05);
  else lo.value = Math.max(-1, Number(hi.value) - 0.05);
  if (Number(lo.value) >= Number(hi.value)) lo.value = Number(hi.value) - 0.05;
}

function region() {
  const corner = (end) => AXES.map((axis) => Number($(`#region-${end}-${axis}`).value));
  return { min: corner('min'), max: corner('max') };
}

// --- the view ----------------------------------------------------------------------------------------

function ensureViewer() {
  if (state.viewer) return state.viewer;
  try {
    state.viewer = new ShapeViewer($('#viewer'));
  } catch (err) {
    $('#viewer .placeholder').textContent = `This browser cannot show 3-D here (WebGL: ${err.message}); the download buttons still work.`;
  }
  return state.viewer;
}

async function showShape(url, label) {
  const viewer = ensureViewer();
  if (!viewer) return;
  try {
    const glb = await state.api.bytes(url);
    await viewer.show(glb, label);
  } catch (err) { showError(err); }
}

// --- jobs --------------------------------------------------------------------------------------------

function formBody(form) {
  const data = new FormData(form);
  const number = (name) => { const v = data.get(name); return v === null || v === '' ? undefined : Number(v); };
  const body = { model: state.model, steps: number('steps') }; // unset fields are left out of the JSON
  switch (form.dataset.job) {
    case 'generate':
      return { ...body, n: number('n'), seed: number('seed'), sampler: data.get('sampler') || undefined };
    case 'interpolate':
      return { ...body, a: sourceValue(form, 'a'), b: sourceValue(form, 'b'), method: data.get('method'),
        alphas: String(data.get('alphas')).split(/[\s,]+/).filter(Boolean).map(Number) };
    case 'part-replace':
      return { ...body, a: sourceValue(form, 'a'), b: sourceValue(form, 'b'), region: [region()] };
    case 'part-regenerate':
      return { ...body, a: sourceValue(form, 'a'), n: number('n'), seed: number('seed'), region: [region()] };
    default:
      throw new Error(`unknown form ${form.dataset.job}`);
  }
}

function invertBody(form) {
  const file = $('#file').files[0];
  if (!file) throw new Error('Choose or drop a mesh file first.');
  const data = new FormData();
  data.append('file', file, file.name);
  const fields = new FormData(form);
  for (const name of ['refine_steps', 'mesh_upsample', 'up']) {
    const value = fields.get(name);
    if (value !== '' && value !== null) data.append(name, value);
  }
  // The view, the region editor and the gallery's shapes share the model's frame, so the result comes back in it.
  data.append('frame', 'model');
  if (state.model) data.append('model', state.model);
  return data;
}

async function submit(event) {
  event.preventDefault();
  const form = event.currentTarget;
  clearError();
  const button = $('button[type=submit]', form);
  button.disabled = true;
  const status = $('#job-status');
  const before = [status.textContent, status.dataset.status];
  status.textContent = `submitting ${form.dataset.job}…`;
  status.dataset.status = 'submitting';
  try {
    const body = form.dataset.job === 'invert' ? invertBody(form) : formBody(form);
    const created = await state.api.submit(form.dataset.job, body);
    const info = await state.api.job(created.job_id);
    remember(info);
    follow(created.job_id, info);
  } catch (err) {
    [status.textContent, status.dataset.status] = before;
    showError(err);
  } finally {
    button.disabled = false;
  }
}

function follow(id, info) {
  state.watch?.abort();
  const watch = new AbortController();
  state.watch = watch;
  state.jobId = id;
  $('#job-id').textContent = id;
  $('#results').replaceChildren();
  onInfo(info);
  if (isFinished(info)) { finished(info); return; }
  state.api.watch(id, (i) => { if (state.jobId === id) onInfo(i); }, watch.signal)
    .then((last) => { if (state.jobId === id) finished(last); })
    .catch((err) => { if (!watch.signal.aborted) showError(err); });
}

function onInfo(info) {
  const progress = $('#job-progress');
  let text = `${info.type} on ${info.model}: ${info.status}`;
  if (info.status === 'queued') {
    text += info.waiting_for_worker ? ' — waiting for a worker of this model'
      : info.queue_position != null ? ` — ${info.queue_position} job${info.queue_position === 1 ? '' : 's'} ahead` : '';
  }
  if (info.cancel_requested && !isFinished(info)) text += ' (cancel requested)';
  $('#job-status').textContent = text;
  $('#job-status').dataset.status = info.status;
  const p = info.progress;
  if (p && p.total) {
    progress.max = p.total;
    progress.value = p.step;
    $('#job-stage').textContent = `${p.stage} ${p.step}/${p.total}`;
  } else if (info.status === 'succeeded') {
    progress.max = 1; progress.value = 1;
  } else {
    progress.removeAttribute('value');
    $('#job-stage').textContent = '';
  }
  $('#cancel').disabled = isFinished(info);
}

function finished(info) {
  onInfo(info);
  remember(info);
  if (info.status === 'succeeded') {
    const seconds = info.timings?.total ?? (info.finished_at - info.started_at);
    $('#job-stage').textContent = `done in ${seconds.toFixed(1)} s`;
    showResults(info);
  } else if (info.status === 'failed' && info.error) {
    showError(new ApiError(0, info.error.error_type, info.error.error));
  }
}

function showResults(info) {
  const cards = info.results.map((r) => {
    const el = document.createElement('div');
    el.className = 'result';
    const glb = r.formats?.glb || r.url;
    const what = r.seed != null ? ` · seed ${r.seed}` : r.alpha != null ? ` · α ${r.alpha}` : '';
    const view = button(`Shape ${r.index}${what}`, () => { select(el, glb, r.handle); });
    const head = document.createElement('div');
    head.className = 'row';
    head.append(view);
    const downloads = document.createElement('div');
    downloads.className = 'row';
    for (const fmt of DOWNLOADS) {
      const file = `${info.id}_${r.index}.${fmt}`;
      downloads.append(button(fmt.toUpperCase(), () => download(r.formats?.[fmt], glb, fmt, file)));
    }
    const handle = document.createElement('div');
    handle.className = 'row';
    if (r.handle) {
      const code = document.createElement('code');
      code.className = 'mono handle';
      code.textContent = r.handle;
      handle.append(code, button('use as A', () => useAs('a', r.handle)), button('use as B', () => useAs('b', r.handle)));
    }
    el.append(head, downloads, handle);
    el.dataset.glb = glb;
    return el;
  });
  $('#results').replaceChildren(...cards);
  if (cards.length) select(cards[0], cards[0].dataset.glb, info.results[0].handle);
}

function select(el, url, label) {
  for (const c of document.querySelectorAll('.result')) c.classList.toggle('active', c === el);
  showShape(url, label || url);
}

function useAs(name, handle) {
  for (const fieldset of document.querySelectorAll(`fieldset.source[data-name=${name}]`)) {
    $('select', fieldset).value = handle;
    $('select', fieldset).dataset.chosen = 'yes';
    sourceChanged(fieldset);
  }
}

// The stored file where the worker kept this format (url), else one converted here from the GLB.
async function download(url, glbUrl, fmt, filename) {
  try {
    const data = url ? await state.api.bytes(url) : await convertGlb(await state.api.bytes(glbUrl), fmt);
    const blob = new Blob([data], { type: MIME_TYPES[fmt] });
    const a = Object.assign(document.createElement('a'), { href: URL.createObjectURL(blob), download: filename });
    a.click();
    setTimeout(() => URL.revokeObjectURL(a.href), 10_000);
  } catch (err) { showError(err); }
}

function button(text, onClick) {
  const b = Object.assign(document.createElement('button'), { type: 'button', textContent: text });
  b.addEventListener('click', onClick);
  return b;
}

async function cancel() {
  if (!state.jobId) return;
  try { onInfo(await state.api.cancel(state.jobId)); } catch (err) { showError(err); }
}

// --- tabs, upload, start -----------------------------------------------------------------------------

function selectTab(tab) {
  state.tab = tab;
  for (const b of document.querySelectorAll('#tabs button')) b.setAttribute('aria-selected', String(b.dataset.tab === tab));
  for (const form of document.querySelectorAll('form.tab-panel')) form.hidden = form.dataset.job !== tab;
  const part = PART_TABS.has(tab);
  const fieldset = $('#region');
  fieldset.hidden = !part;
  if (part) {
    $(`#form-${tab}`).append(fieldset); // the region editor sits inside the active part form
    previewSourceA();
  } else {
    state.viewer?.setBox(null);
  }
}

function bindUpload() {
  const zone = $('#dropzone');
  const input = $('#file');
  const label = () => { $('#drop-label').textContent = input.files[0] ? `${input.files[0].name} (${input.files[0].size} bytes)` : 'Drop a mesh here'; };
  input.addEventListener('change', label);
  zone.addEventListener('dragover', (e) => { e.preventDefault(); zone.classList.add('over'); });
  zone.addEventListener('dragleave', () => zone.classList.remove('over'));
  zone.addEventListener('drop', (e) => {
    e.preventDefault();
    zone.classList.remove('over');
    if (e.dataTransfer.files.length) { input.files = e.dataTransfer.files; label(); }
  });
}

function init() {
  $('#key-form').addEventListener('submit', (e) => e.preventDefault());
  const key = $('#api-key');
  key.value = state.api.key;
  key.addEventListener('change', () => {
    state.api.key = key.value.trim();
    localStorage.setItem(KEY_KEY, state.api.key);
    clearError();
    loadModels();
  });
  $('#model').addEventListener('change', (e) => selectModel(e.target.value));
  $('#form-generate select.sampler').addEventListener('change', updateStepsHint);
  for (const b of document.querySelectorAll('#tabs button')) b.addEventListener('click', () => selectTab(b.dataset.tab));
  for (const form of document.querySelectorAll('form.tab-panel')) form.addEventListener('submit', submit);
  $('#alpha').addEventListener('input', (e) => {
    $('#alpha-out').textContent = e.target.value;
    $('#form-interpolate input[name=alphas]').value = e.target.value;
  });
  $('#cancel').addEventListener('click', cancel);
  bindUpload();
  buildRegion();
  renderGallery();
  refreshSources();
  loadModels();
}

init();
