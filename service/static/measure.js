// Measure the room (result.json planes[i].dimensions, layout, layout.json / floorplan.svg / floorplan.dxf).
//
// Everything of this feature lives here; app.js calls renderMeasure(...) with the finished job, and
// attach3D(viewer) once the 3D view is up.
//
// The measure tool: two clicks on a photo give two 3D points in camera 1's frame (OpenCV, metres), each the
// pixel's ray cut with the plane drawn there (views/{k}/labels.png gives the plane id, result.json its
// normal·X + offset = 0), or, on a pixel with no plane, the depth map's point (views/{k}/depth.png, mm) with a
// warning. The distance is |X_a - X_b|: the geometry result.json gives. In the 3D view, two clicks (with
// "measure in 3D" ticked) pick two points of the drawn planes. The scale source is always shown, with a
// warning when it is the network's. Hovering a photo shows the plane's kind and dimensions.
import * as api from './api.js';

const $ = (id) => document.getElementById(id);
const SCALE_WORDS = {
  baseline: 'the baseline you gave',
  known_distance: 'the distance you gave',
  poses: 'the device poses you gave',
  network: "the network's own scale",
  'network+floor': "the network's scale and the camera's height above the floor",
};
const NETWORK_WARNING = "The scale is the network's own: lengths may be off by tens of percent. Give a baseline, a known distance or device poses for metric lengths.";
const m = { result: null, view: 0, maps: new Map(), points: [], viewer: null, points3d: [] };

/** Decode a PNG (8- or 16-bit grey, not interlaced) into {width, height, data: Uint16Array}. */
export async function decodeGreyPng(buffer) {
  const bytes = new Uint8Array(buffer);
  const dv = new DataView(buffer);
  let pos = 8;
  let width = 0;
  let height = 0;
  let depth = 8;
  const idat = [];
  while (pos < bytes.length) {
    const len = dv.getUint32(pos);
    const type = String.fromCharCode(...bytes.subarray(pos + 4, pos + 8));
    const body = bytes.subarray(pos + 8, pos + 8 + len);
    if (type === 'IHDR') {
      width = dv.getUint32(pos + 8);
      height = dv.getUint32(pos + 12);
      depth = body[8];
      if (body[9] !== 0 || body[12] !== 0) throw new Error('only grey, non-interlaced PNGs');
    } else if (type === 'IDAT') idat.push(body);
    else if (type === 'IEND') break;
    pos += 12 + len;
  }
  const stream = new Blob(idat).stream().pipeThrough(new DecompressionStream('deflate'));
  const raw = new Uint8Array(await new Response(stream).arrayBuffer());
  const bpp = depth / 8;
  const stride = width * bpp;
  const out = new Uint8Array(height * stride);
  for (let y = 0; y < height; y++) {
    const f = raw[y * (stride + 1)];
    const src = raw.subarray(y * (stride + 1) + 1, (y + 1) * (stride + 1));
    const row = y * stride;
    for (let x = 0; x < stride; x++) {
      const a = x >= bpp ? out[row + x - bpp] : 0;
      const b = y > 0 ? out[row - stride + x] : 0;
      const c = x >= bpp && y > 0 ? out[row - stride + x - bpp] : 0;
      let v = src[x];
      if (f === 1) v += a;
      else if (f === 2) v += b;
      else if (f === 3) v += (a + b) >> 1;
      else if (f === 4) {
        const p = a + b - c;
        const pa = Math.abs(p - a);
        const pb = Math.abs(p - b);
        const pc = Math.abs(p - c);
        v += pa <= pb && pa <= pc ? a : pb <= pc ? b : c;
      }
      out[row + x] = v & 255;
    }
  }
  const data = new Uint16Array(width * height);
  for (let i = 0; i < width * height; i++) data[i] = depth === 16 ? (out[2 * i] << 8) | out[2 * i + 1] : out[i];
  return { width, height, data };
}

function scaleSource(result) {
  return result.scale_source || 'network';
}

function planeText(plane) {
  const d = plane.dimensions;
  if (!d) return `plane ${plane.id}`;
  const size = d.orientation === 'horizontal'
    ? `${d.width_m.toFixed(2)} × ${(d.depth_m ?? 0).toFixed(2)} m`
    : `${d.width_m.toFixed(2)} m wide × ${d.height_m.toFixed(2)} m high`;
  return `plane ${plane.id} · ${d.kind} · ${size} · ${d.area_m2.toFixed(2)} m²`;
}

/** The finished job's measure tool, hover and plan view. */
export function renderMeasure({ jobUrl, result, links, photos, findLink }) {
  m.result = result;
  m.jobUrl = jobUrl;
  m.links = links;
  m.photos = photos;
  m.findLink = findLink;
  m.maps = new Map();
  m.points = [];
  m.points3d = [];
  const views = Array.isArray(result.views) ? result.views : [];
  const select = $('measure-view');
  select.replaceChildren(...views.map((v, i) => new Option(`view ${i + 1}`, String(i))));
  select.onchange = () => showView(Number(select.value));
  $('measure-canvas').onclick = onClick;
  $('measure-canvas').onmousemove = onHover;
  $('measure-clear').onclick = () => {
    m.points = [];
    m.points3d = [];
    m.viewer?.markPoints([]);
    draw();
    showDistance(null);
  };
  const src = scaleSource(result);
  $('measure-scale').textContent = `Scale from ${SCALE_WORDS[src] || src}.`;
  $('measure-scale').dataset.source = src;
  showDistance(null);
  renderPlan(result, links, findLink);
  if (views.length) showView(0);
}

async function viewMaps(k) {
  if (!m.maps.has(k)) {
    const url = (name) => m.findLink(m.links, new RegExp(`/views/${k}/${name}\\.png$`)) || `${m.jobUrl}/views/${k}/${name}.png`;
    const [labels, depth] = await Promise.all([
      api.getArrayBuffer(url('labels')).then(decodeGreyPng),
      api.getArrayBuffer(url('depth')).then(decodeGreyPng),
    ]);
    let image = null;
    const local = m.photos?.[k]?.file;
    try {
      image = await createImageBitmap(local && m.photos.length === m.result.views.length ? local : await api.getBlob(url('segmentation')));
    } catch {
      image = null;
    }
    m.maps.set(k, { labels, depth, image });
  }
  return m.maps.get(k);
}

async function showView(k) {
  m.view = k;
  const canvas = $('measure-canvas');
  canvas.dataset.state = 'loading';
  try {
    const maps = await viewMaps(k);
    canvas.width = maps.labels.width;
    canvas.height = maps.labels.height;
    canvas.dataset.state = 'ready';
    canvas.dataset.view = String(k);
    draw();
  } catch (err) {
    canvas.dataset.state = 'error';
    $('measure-hover').textContent = `This view cannot be measured: ${err.message}`;
  }
}

function draw() {
  const canvas = $('measure-canvas');
  const maps = m.maps.get(m.view);
  if (!maps) return;
  const ctx = canvas.getContext('2d');
  if (maps.image) ctx.drawImage(maps.image, 0, 0, canvas.width, canvas.height);
  else ctx.clearRect(0, 0, canvas.width, canvas.height);
  const here = m.points.filter((p) => p.view === m.view);
  ctx.lineWidth = 2;
  ctx.strokeStyle = '#ffd400';
  if (here.length === 2) {
    ctx.beginPath();
    ctx.moveTo(here[0].x + 0.5, here[0].y + 0.5);
    ctx.lineTo(here[1].x + 0.5, here[1].y + 0.5);
    ctx.stroke();
  }
  for (const p of here) {
    ctx.fillStyle = p.plane ? '#ffd400' : '#ff4d4d';
    ctx.beginPath();
    ctx.arc(p.x + 0.5, p.y + 0.5, 5, 0, 2 * Math.PI);
    ctx.fill();
    ctx.stroke();
  }
  canvas.dataset.points = String(m.points.length);
}

/** Canvas event -> pixel of the view (pixel centres at integers). */
function pixelOf(event) {
  const canvas = event.currentTarget;
  const rect = canvas.getBoundingClientRect();
  const x = ((event.clientX - rect.left) * canvas.width) / rect.width - 0.5;
  const y = ((event.clientY - rect.top) * canvas.height) / rect.height - 0.5;
  return [Math.round(x * 10) / 10, Math.round(y * 10) / 10];
}

function at(map, x, y) {
  const u = Math.min(map.width - 1, Math.max(0, Math.round(x)));
  const v = Math.min(map.height - 1, Math.max(0, Math.round(y)));
  return map.data[v * map.width + u];
}

/** The 3D point (camera 1, metres) seen at pixel (x, y) of view k, and how it was found. */
export function pointAt(result, k, x, y, labelId, depthMm) {
  const view = result.views[k];
  const K = view.K;
  const T = view.T_1_from_k;
  const r = [(x - K[0][2]) / K[0][0], (y - K[1][2]) / K[1][1], 1]; // camera-k ray, z = 1
  const dir = [0, 1, 2].map((i) => T[i][0] * r[0] + T[i][1] * r[1] + T[i][2] * r[2]);
  const origin = [T[0][3], T[1][3], T[2][3]];
  const plane = labelId ? result.planes.find((p) => p.id === labelId) : null;
  if (plane) {
    const n = plane.normal;
    const denom = n[0] * dir[0] + n[1] * dir[1] + n[2] * dir[2];
    const s = -(n[0] * origin[0] + n[1] * origin[1] + n[2] * origin[2] + plane.offset) / denom;
    if (Number.isFinite(s) && s > 0) return { X: origin.map((o, i) => o + s * dir[i]), plane };
  }
  if (!depthMm) return null;
  const z = depthMm / 1000;
  return { X: origin.map((o, i) => o + z * dir[i]), plane: null };
}

function onClick(event) {
  const maps = m.maps.get(m.view);
  if (!maps) return;
  const [x, y] = pixelOf(event);
  const id = at(maps.labels, x, y);
  const hit = pointAt(m.result, m.view, x, y, id, at(maps.depth, x, y));
  if (m.points.length >= 2) m.points = [];
  if (!hit) {
    $('measure-warning').textContent = 'Nothing was reconstructed at that pixel: pick another point.';
    $('measure-warning').hidden = false;
    return;
  }
  m.points.push({ view: m.view, x, y, X: hit.X, plane: hit.plane ? hit.plane.id : 0 });
  draw();
  if (m.points.length === 2) showDistance(m.points);
}

function onHover(event) {
  const maps = m.maps.get(m.view);
  if (!maps) return;
  const [x, y] = pixelOf(event);
  const id = at(maps.labels, x, y);
  const plane = id ? m.result.planes.find((p) => p.id === id) : null;
  $('measure-hover').textContent = plane ? planeText(plane) : 'no plane here';
  $('measure-hover').dataset.plane = String(plane ? plane.id : 0);
}

function showDistance(points) {
  const out = $('measure-result');
  const warn = $('measure-warning');
  const notes = [];
  if (!points) {
    out.textContent = 'Click two points on a photo (or tick "measure in 3D" and click the 3D view).';
    delete out.dataset.distanceM;
    delete out.dataset.points;
  } else {
    const [a, b] = points;
    const d = Math.hypot(a.X[0] - b.X[0], a.X[1] - b.X[1], a.X[2] - b.X[2]);
    out.textContent = `${d.toFixed(3)} m`;
    out.dataset.distanceM = String(d);
    out.dataset.points = JSON.stringify(points.map((p) => ({ view: p.view, x: p.x, y: p.y, plane: p.plane })));
    if (points.some((p) => p.plane === 0)) notes.push('A point falls on no plane: it comes from the depth map only.');
  }
  if (scaleSource(m.result).startsWith('network')) notes.push(NETWORK_WARNING);
  warn.textContent = notes.join(' ');
  warn.hidden = !notes.length;
}

// ------------------------------------------------------------------ the 3D view

/** Measure in the 3D view: with "measure in 3D" ticked, two clicks pick two points of the drawn planes. */
export function attach3D(viewer) {
  m.viewer = viewer;
  const canvas = viewer.canvas;
  if (canvas.dataset.measureAttached) return;
  canvas.dataset.measureAttached = 'true';
  let down = null;
  canvas.addEventListener('pointerdown', (e) => (down = [e.clientX, e.clientY]));
  canvas.addEventListener('pointerup', (e) => {
    if (!$('measure-3d').checked || !down || Math.hypot(e.clientX - down[0], e.clientY - down[1]) > 4) return;
    const hit = m.viewer.pick(e.clientX, e.clientY);
    if (!hit) return;
    if (m.points3d.length >= 2) m.points3d = [];
    m.points3d.push(hit);
    m.viewer.markPoints(m.points3d);
    if (m.points3d.length === 2) {
      // glTF axes are diag(1, -1, -1) of camera 1's: the distance is the same
      const pts = m.points3d.map((p) => ({ view: -1, x: null, y: null, X: [p.x, -p.y, -p.z], plane: p.plane ?? -1 }));
      showDistance(pts);
    }
  });
}

// ------------------------------------------------------------------ the plan view

function renderPlan(result, links, findLink) {
  const box = $('plan-panel');
  const layout = result.layout;
  const svgUrl = findLink(links, /\/floorplan\.svg$/);
  box.hidden = !layout && !(result.skipped_outputs || []).length;
  const img = $('plan-image');
  const list = $('plan-walls');
  list.replaceChildren();
  $('plan-warning').hidden = !result.layout_warning;
  $('plan-warning').textContent = result.layout_warning ? `Floor plan: ${result.layout_warning}.` : '';
  if (layout) {
    const src = SCALE_WORDS[layout.scale_source] || layout.scale_source;
    $('plan-summary').textContent = `${layout.walls.length} wall${layout.walls.length === 1 ? '' : 's'} · floor ${layout.floor_area_m2.toFixed(2)} m² (${layout.floor_seen_m2.toFixed(2)} m² seen) · scale from ${src}`;
    for (const w of layout.walls) {
      const li = document.createElement('li');
      li.textContent = `wall ${w.id}: ${w.length_m.toFixed(3)} m${w.closed ? '' : ' (the part seen)'}, ${w.height_m.toFixed(2)} m high`;
      li.dataset.lengthM = String(w.length_m);
      list.append(li);
    }
  } else {
    $('plan-summary').textContent = '';
  }
  const downloads = $('plan-downloads');
  downloads.replaceChildren();
  for (const name of ['floorplan.svg', 'floorplan.dxf', 'layout.json']) {
    const url = findLink(links, new RegExp(`/${name.replace('.', '\\.')}$`));
    if (!url) continue;
    const a = document.createElement('a');
    a.href = url;
    a.textContent = name;
    a.download = name;
    a.addEventListener('click', async (e) => {
      if (!api.getKey()) return;
      e.preventDefault();
      const tmp = document.createElement('a');
      tmp.href = URL.createObjectURL(await api.getBlob(url));
      tmp.download = name;
      tmp.click();
    });
    downloads.append(a, ' ');
  }
  const skipped = result.skipped_outputs || [];
  for (const reason of new Set(skipped.map((s) => s.reason))) {
    const names = skipped.filter((s) => s.reason === reason).map((s) => `${s.output} not made`);
    const span = document.createElement('span');
    span.className = 'hint';
    span.title = reason;
    // the reason repeats the layout's warning (shown above) in brackets: keep its first part here
    span.textContent = `${names.join(', ')}: ${reason.split(' (')[0]}. `;
    downloads.append(span);
  }
  img.hidden = !svgUrl;
  img.removeAttribute('src');
  if (svgUrl) {
    api.getBlob(svgUrl).then(
      (blob) => (img.src = URL.createObjectURL(blob)),
      () => (img.hidden = true),
    );
  }
}
