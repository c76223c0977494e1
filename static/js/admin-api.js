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

export async function adminCall(method, url, body) {
  const response = await fetch(url, {
    method,
    credentials: "same-origin",
    headers: { "Content-Type": "application/json", "X-CSRF-Token": document.body.dataset.csrf },
    body: body === undefined ? undefined : JSON.stringify(body),
  });
  const answer = await response.json().catch(() => null);
  if (!response.ok) throw new Error(problem(answer, response.status));
  return answer;
}
