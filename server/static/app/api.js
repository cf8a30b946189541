// The public wavediff API, as the SDK speaks it: JSON in, typed errors out, progress over Server-Sent Events.
// The UI talks to the server only through this module and only through /v1, like users' code does.

export class ApiError extends Error {
  constructor(status, errorType, message) {
    super(message);
    this.status = status;
    this.errorType = errorType;
  }

  static async from(response) {
    let body = {};
    try { body = await response.json(); } catch { /* not JSON: keep the status line */ }
    return new ApiError(response.status, body.error_type || 'http_error', body.error || response.statusText);
  }

  toString() { return `${this.status} ${this.errorType}: ${this.message}`; }
}

export class Api {
  constructor(key = '') { this.key = key; }

  headers(extra = {}) {
    return this.key ? { ...extra, Authorization: `Bearer ${this.key}` } : extra;
  }

  async request(method, path, body) {
    const init = { method, headers: this.headers() };
    if (body instanceof FormData) init.body = body;
    else if (body !== undefined) {
      init.body = JSON.stringify(body);
      init.headers['Content-Type'] = 'application/json';
    }
    const response = await fetch(path, init);
    if (!response.ok) throw await ApiError.from(response);
    return response.json();
  }

  models() { return this.request('GET', '/v1/models'); }
  submit(jobType, body) { return this.request('POST', `/v1/${jobType}`, body); }
  job(id) { return this.request('GET', `/v1/jobs/${encodeURIComponent(id)}`); }
  cancel(id) { return this.request('DELETE', `/v1/jobs/${encodeURIComponent(id)}`); }

  async bytes(url) {
    const response = await fetch(url, { headers: this.headers() });
    if (!response.ok) throw await ApiError.from(response);
    return response.arrayBuffer();
  }

  // Follow a job until it finishes: its SSE stream (read with fetch, since EventSource cannot send the
  // API key), and polling once a second where the stream drops. onInfo gets every JobInfo.
  async watch(id, onInfo, signal) {
    for (;;) {
      try {
        const last = await this.#stream(id, onInfo, signal);
        if (last && isFinished(last)) return last;
      } catch (err) {
        if (signal?.aborted || err instanceof ApiError) throw err;
      }
      await sleep(1000, signal);
      const info = await this.job(id);
      onInfo(info);
      if (isFinished(info)) return info;
    }
  }

  async #stream(id, onInfo, signal) {
    const response = await fetch(`/v1/jobs/${encodeURIComponent(id)}/events`,
      { headers: this.headers({ Accept: 'text/event-stream' }), signal });
    if (!response.ok) throw await ApiError.from(response);
    const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
    let buffer = '';
    let last = null;
    for (;;) {
      const { value, done } = await reader.read();
      if (done) return last;
      buffer += value;
      let end;
      while ((end = buffer.indexOf('\n\n')) >= 0) {
        const event = parseEvent(buffer.slice(0, end));
        buffer = buffer.slice(end + 2);
        if (!event) continue;
        if (event.name === 'error') throw new ApiError(503, event.data.error_type, event.data.error);
        last = event.data;
        onInfo(last);
        if (event.name === 'done') return last;
      }
    }
  }
}

function parseEvent(chunk) {
  let name = 'message';
  const data = [];
  for (const line of chunk.split('\n')) {
    if (line.startsWith('event:')) name = line.slice(6).trim();
    else if (line.startsWith('data:')) data.push(line.slice(5).trimStart());
  }
  return data.length ? { name, data: JSON.parse(data.join('\n')) } : null;
}

export const isFinished = (info) => ['succeeded', 'failed', 'canceled'].includes(info.status);

function sleep(ms, signal) {
  return new Promise((resolve, reject) => {
    const timer = setTimeout(resolve, ms);
    signal?.addEventListener('abort', () => { clearTimeout(timer); reject(signal.reason); }, { once: true });
  });
}
