// Known scale (options.scale, docs/api.md "Known scale"): a baseline, two clicked points of photo 1 and
// their distance, or a poses JSON file. Everything of this feature lives here; app.js calls
// initKnownScale, updateScalePhoto (when the photos change), collectScale (on submit), renderScale (result).
//
// Orientation (docs/api.md, "Orientation"): photo 1 is drawn upright, EXIF orientation applied by the same
// decode that gave its size (photos.js readPhotoSize: createImageBitmap), and the points are sent in pixels
// of that upright photo, the coordinates the server checks and uses. A portrait phone photo stored
// landscape therefore takes its points as the person sees it.
import { ApiError } from './api.js';

const $ = (id) => document.getElementById(id);
const MIN_POINT_PX = 5; // options.py MIN_POINT_SEPARATION_PX
const scale = { photo: null, image: null, points: [], poses: null };

export function initKnownScale() {
  for (const radio of document.querySelectorAll('input[name="scale-kind"]')) {
    radio.addEventListener('change', showKind);
  }
  $('scale-canvas').addEventListener('click', onCanvasClick);
  $('scale-clear').addEventListener('click', () => {
    scale.points = [];
    drawPoints();
  });
  $('scale-poses').addEventListener('change', onPosesFile);
  showKind();
}

function kind() {
  return document.querySelector('input[name="scale-kind"]:checked')?.value || 'none';
}

function showKind() {
  const k = kind();
  $('baseline-row').hidden = k !== 'baseline';
  $('distance-row').hidden = k !== 'distance';
  $('poses-row').hidden = k !== 'poses';
  if (k === 'distance') drawPoints();
}

/** photo: the first picked photo ({file, url, width, height, exif}: upright size) or undefined. */
export function updateScalePhoto(photo) {
  if (scale.photo === photo) return;
  scale.photo = photo || null;
  scale.points = [];
  scale.image?.close();
  scale.image = null;
  if (!photo || !photo.width) {
    drawPoints();
    return;
  }
  createImageBitmap(photo.file).then(
    (bitmap) => {
      // EXIF orientation applied: the same decode as readPhotoSize's, so bitmap size = photo's upright size
      if (scale.photo !== photo) return bitmap.close();
      scale.image = bitmap;
      drawPoints();
    },
    () => {
      if (scale.photo === photo) $('scale-points').textContent = 'This browser cannot draw photo 1.';
    },
  );
}

/** Canvas pixel -> pixel of upright photo 1 (EXIF orientation applied), pixel centres at integers. */
function toPhoto(canvas, event) {
  const rect = canvas.getBoundingClientRect();
  const sx = scale.photo.width / rect.width;
  const sy = scale.photo.height / rect.height;
  const x = (event.clientX - rect.left) * sx - 0.5;
  const y = (event.clientY - rect.top) * sy - 0.5;
  return [Math.round(x * 10) / 10, Math.round(y * 10) / 10];
}

function onCanvasClick(event) {
  if (!scale.image) return;
  if (scale.points.length >= 2) scale.points = [];
  scale.points.push(toPhoto(event.currentTarget, event));
  drawPoints();
}

function drawPoints() {
  const canvas = $('scale-canvas');
  const note = $('scale-points');
  const photo = scale.photo;
  canvas.dataset.points = String(scale.points.length);
  if (!photo || !scale.image) {
    canvas.hidden = true;
    note.textContent = photo ? 'Reading photo 1…' : 'Choose the photos first: the points are marked on photo 1.';
    return;
  }
  canvas.hidden = false;
  const width = Math.min(480, photo.width);
  canvas.width = width;
  canvas.height = Math.round((width * photo.height) / photo.width);
  const ctx = canvas.getContext('2d');
  ctx.drawImage(scale.image, 0, 0, canvas.width, canvas.height);
  const k = canvas.width / photo.width;
  const at = ([x, y]) => [(x + 0.5) * k, (y + 0.5) * k];
  if (scale.points.length === 2) {
    ctx.strokeStyle = '#ffd400';
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.moveTo(...at(scale.points[0]));
    ctx.lineTo(...at(scale.points[1]));
    ctx.stroke();
  }
  scale.points.forEach((p, i) => {
    const [cx, cy] = at(p);
    ctx.fillStyle = '#ffd400';
    ctx.strokeStyle = '#1d232a';
    ctx.lineWidth = 2;
    ctx.beginPath();
    ctx.arc(cx, cy, 6, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
    ctx.fillStyle = '#1d232a';
    ctx.font = 'bold 11px system-ui';
    ctx.fillText(String(i + 1), cx - 3, cy + 4);
  });
  const words = scale.points.map((p, i) => `point ${i + 1} at (${p[0]}, ${p[1]})`).join(', ');
  const upright = photo.exif?.orientation > 1 ? ' (upright)' : '';
  note.textContent = scale.points.length
    ? `${words} px of photo 1${upright}${scale.points.length < 2 ? ' — click the second point' : ''}`
    : 'Click two points on photo 1 whose distance you know, best at about the same distance from the camera (a door’s width, a table’s edge).';
}

async function onPosesFile(event) {
  const file = event.target.files?.[0];
  scale.poses = null;
  $('poses-info').textContent = '';
  if (!file) return;
  try {
    const data = JSON.parse(await file.text());
    scale.poses = Array.isArray(data) ? { poses: data } : data;
    const n = Array.isArray(scale.poses.poses) ? scale.poses.poses.length : 0;
    $('poses-info').textContent = `${file.name}: ${n} poses${scale.poses.convention ? `, ${scale.poses.convention}` : ''}`;
  } catch {
    scale.poses = { invalid: file.name };
    $('poses-info').textContent = `${file.name} is not JSON`;
  }
}

function positive(id, what) {
  const value = Number($(id).value);
  if ($(id).value === '' || !Number.isFinite(value) || value <= 0) {
    throw new ApiError(`Please type the ${what} in metres (a number above 0).`);
  }
  return value;
}

/** The options.scale object, or null for none. Throws ApiError with plain words when incomplete. */
export function collectScale() {
  const k = kind();
  if (k === 'baseline') return { baseline_m: positive('scale-baseline', 'distance between the cameras') };
  if (k === 'distance') {
    if (scale.points.length !== 2) throw new ApiError('Please click two points on photo 1 (Known scale).');
    const [p, q] = scale.points;
    if (Math.hypot(p[0] - q[0], p[1] - q[1]) < MIN_POINT_PX) {
      throw new ApiError(`The two points are closer than ${MIN_POINT_PX} pixels: click two points further apart.`);
    }
    return { known_distance: { view: 0, p, q, distance_m: positive('scale-distance', 'distance between the two points') } };
  }
  if (k === 'poses') {
    if (!scale.poses) throw new ApiError('Please attach the poses JSON file (Known scale).');
    if (scale.poses.invalid) throw new ApiError(`${scale.poses.invalid} is not a JSON file of poses.`);
    const out = { poses: scale.poses.poses };
    if (scale.poses.convention) out.convention = scale.poses.convention;
    return out;
  }
  return null;
}

const SOURCE_WORDS = {
  network: 'the network’s depth',
  baseline: 'the baseline you gave',
  known_distance: 'the distance you marked',
  poses: 'the device poses you gave',
};

/** The result's scale line (scale_source, ratio) and its scale_warning. */
export function renderScale(result) {
  const line = $('scale-line');
  const warning = $('scale-warning');
  const source = result?.scale_source || 'network';
  const s = result?.scale;
  line.dataset.source = source;
  let text = `Metric scale from ${SOURCE_WORDS[source] || source}`;
  if (s && s.hint_m != null && s.network_m && source !== 'network') {
    const ratio = s.ratio ?? s.hint_m / s.network_m;
    text += `: ${s.hint_m.toFixed(3)} m given, the network said ${s.network_m.toFixed(3)} m (× ${ratio.toFixed(2)})`;
  }
  line.textContent = `${text}.`;
  warning.hidden = !result?.scale_warning;
  warning.textContent = result?.scale_warning ? `Scale: ${result.scale_warning}` : '';
}
