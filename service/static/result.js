// The result panel's text and images: relative pose, counts, downloads, per-view overlays.
import * as api from './api.js';

const $ = (id) => document.getElementById(id);

/** Every artifact of a job, as [label, url] pairs, from its `links` (nested objects and lists flattened). */
// Feature "intrinsics from EXIF": where the view's K came from (result.json views[k].intrinsics_source).
const INTRINSICS_SOURCES = {
  given: 'K as given',
  exif: 'K from EXIF',
  prior: 'K from a prior (no EXIF focal length)',
  matches: 'focal length from the photos',
  network: "K from the model's field of view",
};

function intrinsicsNote(view) {
  const K = view.K;
  const what = INTRINSICS_SOURCES[view.intrinsics_source];
  if (!what) return '';
  return ` · ${what}${K ? ` (fx ${Math.round(K[0][0])} px)` : ''}`;
}

export function artifactLinks(job) {
  const out = [];
  const walk = (value, label) => {
    if (typeof value === 'string') {
      if (!/^(self|job|cancel)$/i.test(label)) out.push([label, value]);
    } else if (Array.isArray(value)) {
      value.forEach((v, i) => walk(v, `${label} ${i + 1}`));
    } else if (value && typeof value === 'object') {
      if (typeof value.href === 'string') walk(value.href, label);
      else for (const [k, v] of Object.entries(value)) walk(v, label ? `${label} ${k}` : k);
    }
  };
  walk(job.links || {}, '');
  return out;
}

export function findLink(links, pattern) {
  return links.find(([, url]) => pattern.test(url))?.[1];
}

/** Fill the pose table, counts, downloads and views of one finished job. */
export function renderResult({ jobUrl, result, links, photos, onError }) {
  const base = viewBase(links);
  renderPose(result);
  renderCounts(result);
  renderDownloads(links, base, onError);
  renderViews(jobUrl, result, links, base, photos);
}

export function viewsOf(result) {
  return Array.isArray(result?.views) ? result.views : [];
}

/** Rotation angle (degrees) of a unit quaternion [w, x, y, z], or of a 3x3/4x4 rotation matrix. */
export function rotationDeg(view) {
  const q = view.quaternion_wxyz;
  if (Array.isArray(q) && q.length === 4) {
    return (2 * Math.acos(Math.min(1, Math.abs(q[0]))) * 180) / Math.PI;
  }
  const T = view.T_1_from_k;
  const trace = T[0][0] + T[1][1] + T[2][2];
  return (Math.acos(Math.max(-1, Math.min(1, (trace - 1) / 2))) * 180) / Math.PI;
}

function translationOf(view) {
  if (Array.isArray(view.translation_m)) return view.translation_m;
  const T = view.T_1_from_k;
  return [T[0][3], T[1][3], T[2][3]];
}

/** Where a view's pose came from (result.json views[k].twoview), in words. */
function poseSource(tv) {
  if (!tv) return 'network';
  if (tv.pose_source === 'matches') return `photo matches (${tv.inliers} inliers)`;
  if (tv.pose_source === 'matches_rotation') return 'rotation from photo matches, translation from network';
  return `network (${tv.pose_reason})`;
}

function renderPose(result) {
  const body = $('pose-table').querySelector('tbody');
  body.replaceChildren();
  viewsOf(result).forEach((view, i) => {
    if (i === 0) return; // view 1 is the frame itself
    const t = translationOf(view);
    const baseline = Math.hypot(...t);
    const cells = [
      `${i + 1} → 1`,
      t.map((v) => v.toFixed(3)).join(', '),
      rotationDeg(view).toFixed(1),
      baseline.toFixed(3),
      poseSource(view.twoview),
    ];
    const tr = document.createElement('tr');
    for (const text of cells) {
      const td = document.createElement('td');
      td.textContent = text;
      tr.append(td);
    }
    body.append(tr);
  });
}

function renderCounts(result) {
  const counts = result.counts || {};
  const planes = counts.planes ?? (Array.isArray(result.planes) ? result.planes.length : undefined);
  const parts = [];
  if (planes !== undefined) parts.push(`${planes} plane${planes === 1 ? '' : 's'}`);
  if (counts.primitives !== undefined) parts.push(`${counts.primitives} primitives`);
  if (result.model) parts.push(`model ${typeof result.model === 'string' ? result.model : result.model.id || result.model.name}`);
  $('plane-count').textContent = parts.join(' · ') || 'no planes found';
}

function renderDownloads(links, base, onError) {
  const list = $('downloads');
  list.replaceChildren();
  for (const [label, url] of links) {
    const li = document.createElement('li');
    const a = document.createElement('a');
    a.href = url;
    const name = artifactName(url, base);
    a.textContent = name || label.trim();
    a.title = url;
    a.download = name.replace(' · ', '_').replaceAll(' ', '');
    a.addEventListener('click', (e) => downloadWithKey(e, a, onError));
    li.append(a);
    list.append(li);
  }
}

/** `views/0/segmentation.png` -> `view 1 · segmentation.png`; other artifacts by their file name. */
function artifactName(url, base) {
  const path = url.split('?')[0];
  const view = path.match(/\/views\/(\d+)\/([^/]+)$/);
  if (view) return `view ${Number(view[1]) + (base === 0 ? 1 : 0)} · ${view[2]}`;
  return path.split('/').pop() === 'result' ? 'result.json' : path.split('/').pop();
}

/** Links cannot carry the Authorization header: fetch with it and hand the browser a blob. */
async function downloadWithKey(event, a, onError) {
  if (!api.getKey()) return;
  event.preventDefault();
  try {
    const blob = await api.getBlob(a.href);
    const tmp = document.createElement('a');
    tmp.href = URL.createObjectURL(blob);
    tmp.download = a.download;
    tmp.click();
    setTimeout(() => URL.revokeObjectURL(tmp.href), 10000);
  } catch (err) {
    onError(err);
  }
}

function viewImageUrl(jobUrl, links, k, name) {
  return findLink(links, new RegExp(`/views/${k}/${name}\\.png$`)) || `${jobUrl}/views/${k}/${name}.png`;
}

/** Do the API's view folders count from 0 (the default) or from 1? Its links tell. */
function viewBase(links) {
  const keys = links.map(([, url]) => url.match(/\/views\/(\d+)\//)?.[1]).filter(Boolean).map(Number);
  return keys.length ? Math.min(...keys) : 0;
}

/** Each view: the photo picked here (when this page submitted the job) beside its segmentation overlay. */
function renderViews(jobUrl, result, links, base, photos) {
  const box = $('views');
  box.replaceChildren();
  const views = viewsOf(result);
  views.forEach((view, i) => {
    const k = i + base;
    const figure = document.createElement('figure');
    const input = document.createElement('img');
    input.alt = `photo ${i + 1}`;
    input.className = 'input';
    const local = photos[i]?.url;
    if (local && photos.length === views.length) input.src = local;
    const overlay = document.createElement('img');
    overlay.alt = `plane segmentation of photo ${i + 1}`;
    overlay.className = 'overlay';
    setAuthorizedSrc(overlay, viewImageUrl(jobUrl, links, k, 'segmentation'));
    if (!input.src) input.hidden = true;
    const caption = document.createElement('figcaption');
    const w = view.width ? ` · ${view.width}×${view.height}` : '';
    caption.textContent = `View ${i + 1}${w}${view.num_planes !== undefined ? ` · ${view.num_planes} planes` : ''}${intrinsicsNote(view)}`;
    const pair = document.createElement('div');
    pair.className = 'pair';
    pair.append(input, overlay);
    figure.append(pair, caption);
    box.append(figure);
  });
}

/** <img> cannot send the key either: load through fetch into a blob URL. */
async function setAuthorizedSrc(img, url) {
  try {
    const blob = await api.getBlob(url);
    img.src = URL.createObjectURL(blob);
  } catch (err) {
    img.alt = `${img.alt} (not available: ${err.message})`;
    img.classList.add('missing');
  }
}
