// The Plana3R web page: pick photos, enter intrinsics, submit, follow progress, look at the result.
import * as api from './api.js';
import { exifK, readPhotoSize, typicalK } from './photos.js';
import { artifactLinks, findLink, renderResult, viewsOf } from './result.js';
import { collectScale, initKnownScale, renderScale, updateScalePhoto } from './scale.js'; // Known scale
import { attach3D, renderMeasure } from './measure.js'; // Measure the room

const $ = (id) => document.getElementById(id);
const TERMINAL = new Set(['succeeded', 'failed', 'canceled']);
const POLL_MS = 700;
// The 3D view's "upright" toggle starts off: gravity from the photos' lines is not yet proven on every real
// set (docs/runs/2026-12-25-frames.md). A scene written with options.frame "gravity" opens upright anyway.
const UPRIGHT_DEFAULT = false;
const DEFAULT_MODELS = ['tiny'];
const DEFAULT_FOV_MODELS = ['plana3r-v2'];
const STAGE_WORDS = {
  queued: 'Waiting for a free worker',
  preprocess: 'Preparing the photos',
  encode: 'Encoding the photos',
  decode: 'Relating the views',
  primitives: 'Predicting planar primitives',
  twoview: 'Estimating the camera poses',
  merge: 'Merging primitives into planes',
  segment: 'Segmenting each view',
  export: 'Writing the 3D scene and images',
  done: 'Done',
};

const state = {
  files: [], // [{file, width, height, exif, url}] (upright size; exif: photos.js jpegExif)
  fovModels: new Set(DEFAULT_FOV_MODELS),
  predictsFov: null, // whether the selected model predicts its field of view
  job: null,
  jobFiles: [],
  result: null,
  pollTimer: null,
  viewer: null, // created on first result (three.js loads lazily)
  uprightChosen: null, // the upright toggle for this job (null: not chosen yet, the default applies)
  glbCache: new Map(),
};

// ---------------------------------------------------------------- set-up

async function init() {
  wireFiles();
  wireIntrinsics();
  initKnownScale(); // Known scale
  $('job-form').addEventListener('submit', onSubmit);
  $('cancel').addEventListener('click', onCancel);
  $('refresh-recent').addEventListener('click', loadRecent);
  $('api-key').value = api.getKey();
  $('api-key').addEventListener('change', async () => {
    api.setKey($('api-key').value.trim());
    await loadModels();
    loadRecent();
  });
  for (const radio of document.querySelectorAll('input[name="colours"]')) {
    radio.addEventListener('change', () => showScene());
  }
  $('show-cameras').addEventListener('change', () => state.viewer?.setCamerasVisible($('show-cameras').checked));
  $('reset-view').addEventListener('click', () => state.viewer?.resetView());
  $('upright').addEventListener('change', () => {
    state.uprightChosen = $('upright').checked;
    showUpright();
  });

  await loadModels();
  $('model').addEventListener('change', onModelChange);
  document.body.dataset.ready = 'true';
  await loadRecent();
  const fromHash = new URLSearchParams(location.hash.slice(1)).get('job');
  if (fromHash) openJob(fromHash);
}

/** Fill the model list from the server (GET /v1/models), and show the key field when auth is on. */
async function loadModels() {
  const { auth, models } = await api.getModels();
  if (auth) $('key-row').hidden = false; // once shown, keep it (the user may want to change the key)
  const list = models || DEFAULT_MODELS.map((name) => ({ name, predicts_fov: DEFAULT_FOV_MODELS.includes(name) }));
  state.fovModels = new Set(list.filter((m) => m.predicts_fov).map((m) => m.name));
  const select = $('model');
  const previous = select.value;
  select.replaceChildren();
  for (const m of list) select.add(new Option(m.name + (m.predicts_fov ? ' (predicts FoV)' : ''), m.name));
  if (list.some((m) => m.name === previous)) select.value = previous;
  onModelChange();
}

// ---------------------------------------------------------------- photos

function wireFiles() {
  const zone = $('drop-zone');
  $('file-input').addEventListener('change', (e) => {
    addFiles([...e.target.files]);
    e.target.value = '';
  });
  zone.addEventListener('click', (e) => {
    if (e.target === zone || e.target.tagName === 'P') $('file-input').click();
  });
  zone.addEventListener('keydown', (e) => {
    if (e.key === 'Enter' || e.key === ' ') {
      e.preventDefault();
      $('file-input').click();
    }
  });
  for (const type of ['dragenter', 'dragover']) {
    zone.addEventListener(type, (e) => {
      e.preventDefault();
      zone.classList.add('over');
    });
  }
  for (const type of ['dragleave', 'drop']) {
    zone.addEventListener(type, (e) => {
      e.preventDefault();
      zone.classList.remove('over');
    });
  }
  zone.addEventListener('drop', (e) => addFiles([...(e.dataTransfer?.files || [])]));
}

/** Read each photo's size (to prefill intrinsics); keep files the browser cannot read: the server decides. */
async function addFiles(files) {
  for (const file of files) {
    const size = await readPhotoSize(file);
    const entry = { file, url: URL.createObjectURL(file), width: 0, height: 0, unreadable: !size };
    if (size) Object.assign(entry, size);
    state.files.push(entry);
  }
  renderFiles();
  renderIntrinsics();
}

function renderFiles() {
  updateScalePhoto(state.files[0]); // Known scale: the points are marked on photo 1
  const list = $('file-list');
  list.replaceChildren();
  state.files.forEach((entry, i) => {
    const li = document.createElement('li');
    if (!entry.unreadable) {
      const img = document.createElement('img');
      img.src = entry.url;
      img.alt = entry.file.name;
      li.append(img);
    }
    const text = document.createElement('span');
    text.textContent = `${i + 1}. ${entry.file.name} — ${
      entry.unreadable ? 'this browser cannot read it as an image' : `${entry.width}×${entry.height}`
    }${entry.exif?.orientation > 1 ? ' (upright: EXIF orientation applied)' : ''}`;
    const remove = document.createElement('button');
    remove.type = 'button';
    remove.textContent = 'remove';
    remove.addEventListener('click', () => {
      URL.revokeObjectURL(entry.url);
      state.files.splice(i, 1);
      renderFiles();
      renderIntrinsics();
    });
    li.append(text, remove);
    list.append(li);
  });
}

// ---------------------------------------------------------------- intrinsics
// Feature "intrinsics from EXIF": every field may stay empty (the server then takes that photo's K from its
// EXIF, else the model's field of view or a prior); a JPEG's EXIF prefills its row, and the row says where
// its numbers came from. A row left as prefilled from EXIF is sent as null: the server reads the same EXIF
// and records the view's intrinsics_source as "exif" (typed numbers are sent and recorded as "given").

function wireIntrinsics() {
  $('k-shared').addEventListener('change', renderIntrinsics);
  $('k-unknown').addEventListener('change', renderIntrinsics);
  $('fov').addEventListener('change', () => renderIntrinsics({ refill: true }));
}

/** The hint of an empty row depends on whether the model predicts its field of view. */
function onModelChange() {
  const predicts = state.fovModels.has($('model').value);
  if (state.predictsFov === predicts) return; // keep what the user typed (and the focus)
  state.predictsFov = predicts;
  renderIntrinsics();
}

function intrinsicsRows() {
  if (!state.files.length) return [];
  if ($('k-shared').checked) {
    const first = state.files.find((f) => !f.unreadable) || state.files[0];
    return [{ label: 'all', entry: first }];
  }
  return state.files.map((entry, i) => ({ label: String(i + 1), entry }));
}

function serverHint() {
  return state.predictsFov
    ? "left to the server: the photo's EXIF, else the model's field of view"
    : "left to the server: the photo's EXIF, else a prior (a 26 mm-equivalent phone camera: fx = 26 × the diagonal / 43.27)";
}

/** A row's prefill: the user's field of view (when set), else the photo's EXIF, else empty. */
function prefill(entry) {
  const fov = Number($('fov').value);
  if (fov > 0 && entry.width) return { k: typicalK(entry.width, entry.height, fov), how: `your ${fov}° field of view` };
  const fromExif = exifK(entry.width, entry.height, entry.exif);
  if (fromExif) return { k: fromExif.K, how: fromExif.how, exif: true };
  return { k: {}, how: serverHint() };
}

function renderIntrinsics({ refill = false } = {}) {
  const body = $('k-table').querySelector('tbody');
  const unknown = $('k-unknown').checked;
  const old = new Map([...body.querySelectorAll('tr')].map((tr) => [tr.dataset.key, tr]));
  body.replaceChildren();
  $('fov').disabled = unknown;
  for (const { label, entry } of intrinsicsRows()) {
    const tr = document.createElement('tr');
    tr.dataset.key = `${label}:${entry.file.name}:${entry.width}x${entry.height}`;
    const kept = refill ? null : old.get(tr.dataset.key);
    const auto = prefill(entry);
    const typed = kept && readRow(kept);
    const k = typed || (kept ? {} : auto.k);
    tr.dataset.auto = auto.exif ? JSON.stringify(auto.k) : '';
    const th = document.createElement('th');
    th.textContent = label;
    tr.append(th);
    for (const name of ['fx', 'fy', 'cx', 'cy']) {
      const td = document.createElement('td');
      const input = document.createElement('input');
      input.type = unknown ? 'text' : 'number';
      input.step = 'any';
      input.name = name;
      input.placeholder = 'auto';
      input.setAttribute('aria-label', `${name} of photo ${label}`);
      input.disabled = unknown;
      input.value = unknown ? 'unknown' : (k[name] ?? '');
      input.addEventListener('input', () => updateSource(tr));
      td.append(input);
      tr.append(td);
    }
    const source = document.createElement('td');
    source.className = 'k-source';
    tr.append(source);
    tr.dataset.hint = auto.how;
    body.append(tr);
    updateSource(tr);
  }
}

/** The row's "from" cell: EXIF / field of view while untouched, "typed" once edited, the server's rule when empty. */
function updateSource(tr) {
  const cell = tr.querySelector('.k-source');
  const row = readRow(tr);
  const auto = tr.dataset.auto ? JSON.parse(tr.dataset.auto) : null;
  if ($('k-unknown').checked || isEmpty(tr)) cell.textContent = serverHint();
  else if (row && auto && sameK(row, auto)) cell.textContent = tr.dataset.hint;
  else if (row && tr.dataset.hint.startsWith('your') && sameK(row, typicalKOf(tr))) cell.textContent = tr.dataset.hint;
  else cell.textContent = 'typed';
}

function typicalKOf(tr) {
  const [w, h] = tr.dataset.key.split(':').pop().split('x').map(Number);
  return typicalK(w, h, Number($('fov').value));
}

function sameK(a, b) {
  return ['fx', 'fy', 'cx', 'cy'].every((n) => Math.abs(a[n] - b[n]) < 1e-6);
}

function isEmpty(tr) {
  return [...tr.querySelectorAll('input')].every((input) => input.value === '');
}

function readRow(tr) {
  const out = {};
  for (const input of tr.querySelectorAll('input')) {
    if (input.value === '' || input.value === 'unknown') return null;
    out[input.name] = Number(input.value);
  }
  return out;
}

/** The `intrinsics` form field: one object for all photos, a list (one per photo, null: the server decides),
 * or null (every photo's K left to the server). A row still as prefilled from EXIF is null (see above). */
function collectIntrinsics() {
  if ($('k-unknown').checked) return null;
  const trs = [...$('k-table').querySelectorAll('tbody tr')];
  const rows = trs.map((tr, i) => {
    if (isEmpty(tr)) return null;
    const k = readRow(tr);
    if (!k || !Object.values(k).every((v) => Number.isFinite(v))) {
      throw new api.ApiError(
        `Please fill in all of fx, fy, cx and cy (numbers, in pixels) for photo ${i + 1}, or leave all four empty.`,
      );
    }
    if (k.fx <= 0 || k.fy <= 0) throw new api.ApiError('Focal lengths fx and fy must be positive.');
    const auto = tr.dataset.auto ? JSON.parse(tr.dataset.auto) : null;
    return auto && sameK(k, auto) ? null : k;
  });
  if (rows.every((k) => k === null)) return null;
  return $('k-shared').checked ? rows[0] : rows;
}

// ---------------------------------------------------------------- exports for other tools

/** The `outputs` values of the ticked export boxes (colmap, nerfstudio, pointcloud, usdz). */
function exportOutputs() {
  return [...document.querySelectorAll('#exports input[data-output]')]
    .filter((box) => box.checked)
    .map((box) => box.dataset.output);
}

// ---------------------------------------------------------------- submit and progress

async function onSubmit(event) {
  event.preventDefault();
  hideError();
  if ($('api-key').value.trim() !== api.getKey()) api.setKey($('api-key').value.trim());
  try {
    if (state.files.length < 1) throw new api.ApiError('Please choose at least one photo of the room (two or more give the camera motion).');
    const intrinsics = collectIntrinsics();
    const outputs = ['glb', 'ply', 'views', 'json'];
    if ($('want-textured').checked) outputs.push('glb_textured');
    outputs.push(...exportOutputs());
    const options = {
      model: $('model').value,
      g_th: Number($('g-th').value) || 0.5,
      outputs,
      pose: $('pose-mode').value,
      refine: $('want-refine').checked,
    };
    if ($('want-zup').checked) options.frame = 'gravity'; // the downloads' world (docs/api.md "The export frame")
    const knownScale = collectScale(); // Known scale
    if (knownScale) options.scale = knownScale;
    $('submit').disabled = true;
    setStage('Uploading…', 0);
    $('status-panel').hidden = false;
    const job = await api.submitJob(
      state.files.map((f) => f.file),
      intrinsics,
      options,
    );
    followJob(job, state.files.slice());
    loadRecent();
  } catch (err) {
    showError(withPhotoName(err));
    $('status-panel').hidden = !state.job;
  } finally {
    $('submit').disabled = false;
  }
}

/** A problem about one image carries its 0-based `index`: name the photo the user picked. */
function withPhotoName(err) {
  const index = err?.problem?.index;
  const entry = Number.isInteger(index) ? state.files[index] : null;
  if (!entry) return err;
  return new api.ApiError(`${err.message} (photo ${index + 1}: ${entry.file.name})`, err);
}

/** Follow a job until it ends; `localFiles` are the photos picked for it here (shown beside the overlays). */
function followJob(job, localFiles = []) {
  clearTimeout(state.pollTimer);
  state.job = job;
  state.jobFiles = localFiles;
  state.result = null;
  state.glbCache.clear();
  history.replaceState(null, '', `#job=${encodeURIComponent(job.id)}`);
  $('result-panel').hidden = true;
  $('status-panel').hidden = false;
  onJobUpdate(job);
}

async function openJob(id) {
  hideError();
  try {
    followJob(await api.getJson(`v1/jobs/${encodeURIComponent(id)}`));
  } catch (err) {
    showError(err);
  }
}

function jobUrl(job) {
  return `v1/jobs/${encodeURIComponent(job.id)}`;
}

function onJobUpdate(job) {
  if (!state.job || job.id !== state.job.id) return;
  const statusChanged = state.job.status !== job.status;
  state.job = job;
  $('job-line').textContent = `Job ${job.id} — ${job.status}`;
  document.body.dataset.jobStatus = job.status;
  $('cancel').hidden = TERMINAL.has(job.status);
  const progress = job.progress || {};
  if (job.status === 'succeeded') {
    setStage('Done', 1);
    showResult(job);
    loadRecent();
  } else if (job.status === 'failed') {
    setStage('Failed', progress.fraction ?? 0);
    showError(new api.ApiError(api.problemMessage(job.error, job.error?.status || 500)));
    loadRecent();
  } else if (job.status === 'canceled') {
    setStage('Canceled', progress.fraction ?? 0);
    loadRecent();
  } else {
    const stage = job.status === 'queued' ? 'queued' : progress.stage;
    setStage(STAGE_WORDS[stage] || stage || 'Starting', progress.fraction ?? 0);
    if (statusChanged) loadRecent();
    state.pollTimer = setTimeout(poll, POLL_MS);
  }
}

async function poll() {
  const job = state.job;
  try {
    onJobUpdate(await api.getJson(jobUrl(job)));
  } catch (err) {
    if (err.status === 0) {
      // the server may be restarting: keep trying, quietly
      state.pollTimer = setTimeout(poll, POLL_MS * 4);
    } else {
      showError(err);
    }
  }
}

function setStage(words, fraction) {
  $('progress').value = Math.max(0, Math.min(1, fraction));
  $('stage').textContent = `${words} — ${Math.round(Math.max(0, Math.min(1, fraction)) * 100)} %`;
}

async function onCancel() {
  try {
    await api.cancelJob(state.job.id);
    poll();
  } catch (err) {
    showError(err);
  }
}

// ---------------------------------------------------------------- result

async function showResult(job) {
  const links = artifactLinks(job);
  const base = jobUrl(job);
  try {
    state.result = await api.getJson(findLink(links, /\/result$/) || `${base}/result`);
  } catch (err) {
    showError(err);
    return;
  }
  $('result-panel').hidden = false;
  renderResult({ jobUrl: base, result: state.result, links, photos: state.jobFiles, onError: showError });
  renderScale(state.result); // Known scale
  renderMeasure({ jobUrl: base, result: state.result, links, photos: state.jobFiles, findLink }); // Measure
  const texturedUrl = findLink(links, /textured[^/]*\.glb$/);
  $('textured-toggle').hidden = !texturedUrl;
  state.sceneUrls = {
    segmentation: findLink(links, /\/scene\.glb$/) || `${base}/scene.glb`,
    textured: texturedUrl,
  };
  document.querySelector('input[name="colours"][value="segmentation"]').checked = true;
  state.uprightChosen = null;
  await showScene();
}

async function showScene() {
  if (!state.sceneUrls) return;
  const mode = document.querySelector('input[name="colours"]:checked').value;
  const url = state.sceneUrls[mode] || state.sceneUrls.segmentation;
  const canvas = $('viewer');
  canvas.dataset.state = 'loading';
  try {
    if (!state.viewer) {
      const { SceneViewer } = await import('./viewer.js');
      state.viewer = new SceneViewer(canvas);
    }
    if (!state.glbCache.has(url)) state.glbCache.set(url, await api.getArrayBuffer(url));
    const info = await state.viewer.show(state.glbCache.get(url).slice(0), viewsOf(state.result));
    state.viewer.setCamerasVisible($('show-cameras').checked);
    attach3D(state.viewer); // Measure the room: two clicks in the 3D view
    if (state.uprightChosen === null) state.uprightChosen = UPRIGHT_DEFAULT || info.frame?.frame === 'gravity';
    showUpright();
    canvas.dataset.meshes = String(info.meshes);
    canvas.dataset.state = 'ready';
    canvas.dataset.colours = mode;
  } catch (err) {
    canvas.dataset.state = 'error';
    showError(err instanceof api.ApiError ? err : new api.ApiError(`The 3D scene could not be shown: ${err.message}`));
  }
}

/** Apply the upright toggle to the 3D view (disabled when the GLB does not say its gravity). */
function showUpright() {
  const viewer = state.viewer;
  const box = $('upright');
  if (!viewer) return;
  const possible = viewer.canShowUpright();
  box.disabled = !possible;
  box.checked = possible && Boolean(state.uprightChosen);
  const on = viewer.setUpright(box.checked);
  $('viewer').dataset.upright = String(on);
  $('frame-note').textContent = frameNote(viewer.frameInfo, on);
}

function frameNote(info, upright) {
  if (!info) return 'View 1 is the origin.';
  if (!upright) return "Camera 1's frame: view 1 is the origin.";
  const floor = info.floorKnown ? 'the floor at height 0' : 'camera 1 at the origin';
  if (info.source === 'none') return `Upright (${floor}): gravity not decided, the camera taken as held upright.`;
  return `Upright (${floor}): gravity from ${info.source} (confidence ${info.confidence.toFixed(2)}).`;
}

// ---------------------------------------------------------------- recent jobs

async function loadRecent() {
  const list = $('recent');
  let page;
  try {
    page = await api.getJson('v1/jobs?limit=10');
  } catch (err) {
    list.replaceChildren(item(err.status === 401 ? 'Enter your API key to see your jobs.' : err.message));
    return;
  }
  const jobs = Array.isArray(page) ? page : page.jobs || page.items || page.data || [];
  list.replaceChildren();
  if (!jobs.length) list.append(item('No jobs yet.'));
  for (const job of jobs) {
    const li = document.createElement('li');
    const a = document.createElement('a');
    a.href = `#job=${encodeURIComponent(job.id)}`;
    const when = formatTime(job.created_at);
    a.textContent = `${when} · ${job.status} · ${job.id}`;
    a.addEventListener('click', (e) => {
      e.preventDefault();
      openJob(job.id);
    });
    li.append(a);
    li.className = `status-${job.status}`;
    list.append(li);
  }
}

/** Job times come as unix seconds or ISO strings. */
function formatTime(value) {
  if (value === undefined || value === null || value === '') return '';
  const date = typeof value === 'number' ? new Date(value < 1e12 ? value * 1000 : value) : new Date(value);
  return Number.isNaN(date.getTime()) ? String(value) : date.toLocaleString();
}

function item(text) {
  const li = document.createElement('li');
  li.textContent = text;
  return li;
}

// ---------------------------------------------------------------- errors

function showError(err) {
  const box = $('error');
  box.textContent = err?.message || String(err);
  box.hidden = false;
  document.body.dataset.error = 'true';
}

function hideError() {
  $('error').hidden = true;
  delete document.body.dataset.error;
}

init();
