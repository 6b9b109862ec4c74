// The dashboard's only way to the server: the public /api/v1, with the browser-session cookie.
// State-changing requests carry the CSRF token the sign-in returned (kept for this tab only).

export const API = "/api/v1";
const CSRF_KEY = "roadload.csrf";

/** An API error: the problem+json `detail` in plain words, and per-field messages if any. */
export class ApiError extends Error {
  constructor(status, detail, errors = []) {
    super(detail);
    this.status = status;
    this.errors = errors; // [{loc: "body.field", msg}]
  }
}

export function csrfToken() {
  return sessionStorage.getItem(CSRF_KEY);
}

export function setCsrfToken(token) {
  if (token) sessionStorage.setItem(CSRF_KEY, token);
  else sessionStorage.removeItem(CSRF_KEY);
}

async function problem(response) {
  let body = null;
  try {
    body = await response.json();
  } catch {
    body = null;
  }
  const detail = (body && (body.detail || body.title)) || `${response.status} ${response.statusText}`;
  const err = new ApiError(response.status, String(detail), (body && body.errors) || []);
  // A guard's 409 asks to confirm: the same request with confirm: true then proceeds.
  err.confirmRequired = Boolean(body && body.confirm_required);
  return err;
}

function newKey() {
  return crypto.randomUUID ? crypto.randomUUID() : `${Date.now()}-${Math.random()}`;
}

/**
 * Call the API and return the parsed JSON (or text for non-JSON bodies, null for 204).
 * A 503 on a write is retried with the same Idempotency-Key: on the embedded SQLite setup a
 * write can meet a worker's commit and be asked to retry; the key makes the retry safe.
 */
export async function request(method, path, { json, body, headers = {}, query } = {}) {
  const url = new URL(API + path, location.origin);
  for (const [k, v] of Object.entries(query || {})) {
    if (v !== undefined && v !== null && v !== "") url.searchParams.set(k, v);
  }
  const h = { Accept: "application/json", ...headers };
  const writes = method !== "GET" && method !== "HEAD";
  if (writes) {
    const csrf = csrfToken();
    if (csrf) h["X-CSRF-Token"] = csrf;
    if (method === "POST") h["Idempotency-Key"] = newKey();
  }
  let payload = body;
  if (json !== undefined) {
    h["Content-Type"] = "application/json";
    payload = JSON.stringify(json);
  }
  for (let attempt = 0; ; attempt++) {
    const response = await fetch(url, { method, headers: h, body: payload, credentials: "same-origin" });
    if (response.status === 503 && writes && attempt < 4) {
      await new Promise((r) => setTimeout(r, 250 * (attempt + 1)));
      continue;
    }
    if (!response.ok) throw await problem(response);
    if (response.status === 204) return null;
    const type = response.headers.get("content-type") || "";
    return type.includes("json") ? response.json() : response.text();
  }
}

export const get = (path, query) => request("GET", path, { query });
export const post = (path, json, opts = {}) => request("POST", path, { json, ...opts });
export const patch = (path, json) => request("PATCH", path, { json });
export const del = (path) => request("DELETE", path);

/** Every item of a paginated list (the API caps a page; dashboards want the whole list). */
export async function getAll(path, query = {}) {
  const items = [];
  for (let offset = 0; ; ) {
    const page = await get(path, { ...query, limit: 100, offset });
    items.push(...page.items);
    offset += page.items.length;
    if (offset >= page.total || page.items.length === 0) return items;
  }
}

/**
 * Upload a multipart form with progress: fetch cannot report upload progress, XHR can.
 * `onProgress(fraction)` is called as bytes leave the browser.
 */
export function upload(path, formData, onProgress) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    xhr.open("POST", API + path);
    xhr.setRequestHeader("Accept", "application/json");
    const csrf = csrfToken();
    if (csrf) xhr.setRequestHeader("X-CSRF-Token", csrf);
    xhr.setRequestHeader("Idempotency-Key", newKey());
    xhr.upload.addEventListener("progress", (e) => {
      if (e.lengthComputable) onProgress(e.loaded / e.total);
    });
    xhr.addEventListener("load", () => {
      let body = null;
      try {
        body = JSON.parse(xhr.responseText);
      } catch {
        body = null;
      }
      if (xhr.status >= 200 && xhr.status < 300) {
        onProgress(1);
        resolve(body);
      } else {
        const detail = (body && (body.detail || body.title)) || `${xhr.status} ${xhr.statusText}`;
        reject(new ApiError(xhr.status, String(detail), (body && body.errors) || []));
      }
    });
    xhr.addEventListener("error", () => reject(new ApiError(0, "the upload could not reach the server")));
    xhr.send(formData);
  });
}

/**
 * Follow a campaign's Server-Sent Events. `onEvent(data)` gets each status/progress event;
 * returns a function that stops listening. A `timeout` event (the server's stream lifetime)
 * reconnects; `end` closes for good.
 */
export function watchCampaign(id, onEvent, onEnd) {
  let source = null;
  let stopped = false;
  const open = () => {
    source = new EventSource(`${API}/campaigns/${id}/events`);
    for (const kind of ["status", "progress"]) {
      source.addEventListener(kind, (e) => onEvent(JSON.parse(e.data)));
    }
    source.addEventListener("end", (e) => {
      source.close();
      stopped = true;
      onEnd(JSON.parse(e.data));
    });
    source.addEventListener("timeout", () => {
      source.close();
      if (!stopped) open();
    });
  };
  open();
  return () => {
    stopped = true;
    if (source) source.close();
  };
}
