// The participant API, with the session token sent as a Bearer header (cookies are
// dropped inside MTurk's frame, so the header is what keeps the session).

export class ApiError extends Error {
  constructor(status, detail, message) {
    super(message);
    this.status = status;
    this.detail = detail;
  }
}

// Times a request the server answers with 429 is sent again, after its Retry-After, before
// the 429 is the caller's error.
const RATE_LIMIT_TRIES = 3;
const MAX_WAIT_MS = 60_000;

// Retry-After as seconds or as an HTTP date, in milliseconds from now.
function retryAfterMs(response) {
  const value = response.headers.get("Retry-After");
  if (!value) return 1000;
  const seconds = Number(value);
  const ms = Number.isFinite(seconds) ? seconds * 1000 : Date.parse(value) - Date.now();
  return Math.min(Math.max(Number.isFinite(ms) ? ms : 1000, 0), MAX_WAIT_MS);
}

function describe(status, detail) {
  if (status === 503) {
    // The server is up but its database is not (a restart, a failover): not the
    // participant's connection, and over in a moment.
    return "The study is briefly unavailable. Your answers so far are saved; please try again in a minute.";
  }
  if (detail && detail.message === "too_soon") {
    return "The study server has not counted this demonstration as watched yet.";
  }
  if (status === 429 && typeof detail === "string") {
    return `The study server is busy (${detail}). Please try again in a moment.`;
  }
  if (typeof detail === "string") return detail;
  if (detail && typeof detail.message === "string") return detail.message;
  if (Array.isArray(detail) && detail.length) {
    return detail.map((error) => `${(error.loc || []).slice(1).join(".")}: ${error.msg}`).join("; ");
  }
  return `The study server answered with an error (${status}).`;
}

export class Api {
  constructor() {
    this.token = null;
  }

  async request(method, path, body) {
    for (let attempt = 1; ; attempt += 1) {
      const response = await this.send(method, path, body);
      // A 429, and a 503 of a read (safe to repeat), are sent again after Retry-After.
      const again = response.status === 429 || (response.status === 503 && method === "GET");
      if (!again || attempt >= RATE_LIMIT_TRIES) return this.read(response);
      await new Promise((resolve) => setTimeout(resolve, retryAfterMs(response)));
    }
  }

  async send(method, path, body) {
    const headers = { Accept: "application/json" };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    if (this.token) headers.Authorization = `Bearer ${this.token}`;
    let response;
    try {
      response = await fetch(path, {
        method,
        headers,
        body: body === undefined ? undefined : JSON.stringify(body),
        credentials: "same-origin",
        cache: "no-store",
      });
    } catch {
      throw new ApiError(0, null, "The connection to the study server failed. Please check your connection.");
    }
    return response;
  }

  async read(response) {
    if (response.status === 204) return null;
    let data = null;
    try {
      data = await response.json();
    } catch {
      data = null;
    }
    if (!response.ok) {
      const detail = data ? data.detail : null;
      throw new ApiError(response.status, detail, describe(response.status, detail));
    }
    return data;
  }

  get(path) {
    return this.request("GET", path);
  }

  post(path, body) {
    return this.request("POST", path, body === undefined ? {} : body);
  }
}
