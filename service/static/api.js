// Talking to the Plana3R REST API (docs/api.md): bearer key, problem+json errors in plain words.

const KEY_STORAGE = 'plana3r.apiKey';

/** An API error with the words to show a person. */
export class ApiError extends Error {
  constructor(message, { status = 0, type = '', problem = null } = {}) {
    super(message);
    this.status = status;
    this.type = type;
    this.problem = problem;
  }
}

export function getKey() {
  return localStorage.getItem(KEY_STORAGE) || '';
}

export function setKey(key) {
  if (key) localStorage.setItem(KEY_STORAGE, key);
  else localStorage.removeItem(KEY_STORAGE);
}

function headers(extra = {}) {
  const h = { ...extra };
  const key = getKey();
  if (key) h.Authorization = `Bearer ${key}`;
  return h;
}

/** The sentence to show for a problem body (RFC 9457): its detail, else its title. */
export function problemMessage(problem, status) {
  if (problem && typeof problem === 'object') {
    const detail = typeof problem.detail === 'string' ? problem.detail.trim() : '';
    const title = typeof problem.title === 'string' ? problem.title.trim() : '';
    if (status === 401 || problem.status === 401) {
      return `${detail || title || 'This server needs an API key.'} Enter a valid API key above.`;
    }
    if (detail && title && !detail.toLowerCase().startsWith(title.toLowerCase())) return `${title}: ${detail}`;
    if (detail || title) return detail || title;
  }
  if (status === 503) return 'The service is busy right now. Please try again in a little while.';
  if (status >= 500) return `The server had a problem (HTTP ${status}). Please try again.`;
  return `The request failed (HTTP ${status}).`;
}

async function failure(response) {
  let problem = null;
  try {
    problem = await response.json();
  } catch {
    problem = null;
  }
  let message = problemMessage(problem, response.status);
  const retry = response.headers.get('Retry-After');
  if (retry && (response.status === 503 || response.status === 429)) message += ` (try again in ${retry} s)`;
  return new ApiError(message, { status: response.status, type: problem?.type || '', problem });
}

/** fetch() with the key; throws ApiError with plain words on network errors and non-2xx answers. */
export async function request(url, options = {}) {
  let response;
  try {
    response = await fetch(url, { ...options, headers: headers(options.headers) });
  } catch {
    throw new ApiError('Cannot reach the server. Check your connection and that the service is running.');
  }
  if (!response.ok) throw await failure(response);
  return response;
}

export async function getJson(url) {
  return (await request(url, { headers: { Accept: 'application/json' } })).json();
}

/**
 * What this server runs: GET /v1/models -> {data: [{name, predicts_fov}], auth}.
 * Returns {auth, models: [{name, predicts_fov}] | null}; a 401 means auth is on and the key is missing or wrong.
 */
export async function getModels() {
  try {
    const response = await fetch('v1/models', { headers: headers({ Accept: 'application/json' }) });
    if (response.status === 401) return { auth: true, models: null };
    if (!response.ok) return { auth: false, models: null };
    const body = await response.json();
    return { auth: Boolean(body.auth), models: Array.isArray(body.data) ? body.data : null };
  } catch {
    return { auth: false, models: null };
  }
}

/** POST /v1/jobs: images (File[]), intrinsics (object, list, or null), options (object). */
export async function submitJob(files, intrinsics, options) {
  const form = new FormData();
  for (const file of files) form.append('images', file, file.name);
  if (intrinsics !== null) form.append('intrinsics', JSON.stringify(intrinsics));
  form.append('options', JSON.stringify(options));
  const response = await request('v1/jobs', { method: 'POST', body: form, headers: { Accept: 'application/json' } });
  return response.json();
}

export async function getBlob(url) {
  return (await request(url)).blob();
}

export async function getArrayBuffer(url) {
  return (await request(url)).arrayBuffer();
}

export async function cancelJob(id) {
  await request(`v1/jobs/${encodeURIComponent(id)}`, { method: 'DELETE' });
}
