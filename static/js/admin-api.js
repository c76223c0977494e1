// The dashboard's calls to the admin API: the session's cookie and CSRF token, and an
// error that says what the server refused (a 422's fields and ids, or its message).
export function problem(body, status) {
  const detail = body && body.detail;
  if (Array.isArray(detail)) {
    return detail
      .map((d) =>
        d.input !== undefined && (d.loc || [])[1] === "participant_ids"
          ? `${d.input}: ${d.msg}`
          : `${(d.loc || []).slice(1).join(".")}: ${d.msg}`,
      )
      .join("; ");
  }
  return typeof detail === "string" ? detail : `the server answered ${status}`;
}

// What the server refused: its message, and the HTTP status (0: no answer at all).
export class AdminError extends Error {
  constructor(message, status) {
    super(message);
    this.status = status;
  }
}

// One call of the admin API; every dashboard module goes through here. The answer's JSON,
// or an AdminError naming what the server refused (or that it did not answer).
export async function adminCall(method, url, body) {
  let response;
  try {
    response = await fetch(url, {
      method,
      credentials: "same-origin",
      cache: "no-store",
      headers: { "Content-Type": "application/json", "X-CSRF-Token": document.body.dataset.csrf },
      body: body === undefined ? undefined : JSON.stringify(body),
    });
  } catch {
    throw new AdminError("the server did not answer (is it running?)", 0);
  }
  const answer = await response.json().catch(() => null);
  if (!response.ok) throw new AdminError(problem(answer, response.status), response.status);
  return answer;
}
