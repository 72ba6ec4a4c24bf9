// The service's HTTP API, with the key the user typed in (kept in sessionStorage).
const KEY_NAME = 'igbt.apiKey';

export const auth = {
  get key() { return sessionStorage.getItem(KEY_NAME); },
  set(key) { sessionStorage.setItem(KEY_NAME, key.trim()); },
  clear() { sessionStorage.removeItem(KEY_NAME); },
  headers(extra = {}) {
    const h = { Accept: 'application/json', ...extra };
    const key = this.key;
    if (key) h.Authorization = `Bearer ${key}`;
    return h;
  },
};

/** An error answer of the API: `{"error": {"type", "message", "field"}}` (or a network failure). */
export class ApiError extends Error {
  constructor(status, body, path) {
    const err = (body && typeof body === 'object' && body.error) || {};
    super(err.message || (status ? `HTTP ${status}` : 'network error'));
    this.name = 'ApiError';
    this.status = status;
    this.type = err.type || (status ? `http_${status}` : 'network_error');
    this.field = err.field || null;
    this.path = path;
  }
}

/** "type: message (field: x)" for any error. */
export function describe(err) {
  if (err instanceof ApiError) {
    const where = err.field ? ` (field: ${err.field})` : '';
    return `${err.type}: ${err.message}${where}`;
  }
  return String(err && err.message ? err.message : err);
}

export async function errorFrom(res, path) {
  let body = null;
  try { body = await res.json(); } catch { body = null; }
  return new ApiError(res.status, body, path);
}

/** fetch JSON from the API; throws ApiError for every non-2xx answer. */
export async function api(path, { method = 'GET', body, signal } = {}) {
  const headers = auth.headers(body === undefined ? {} : { 'Content-Type': 'application/json' });
  let res;
  try {
    res = await fetch(path, { method, headers, signal, cache: 'no-store',
                              body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (e) {
    if (e && e.name === 'AbortError') throw e;
    throw new ApiError(0, { error: { type: 'network_error', message: `the service is unreachable (${e.message})` } }, path);
  }
  if (!res.ok) throw await errorFrom(res, path);
  if (res.status === 204) return null;
  const text = await res.text();
  return text ? JSON.parse(text) : null;
}
