// Follow the study live: server-sent events from /dashboard/events (read with fetch, so the key is
// sent as a header); where that route is missing, long-poll GET /estimate?min_revision=R&wait=25.
import { ApiError, api, auth, describe, errorFrom } from './api.js';

const sleep = (ms) => new Promise((resolve) => setTimeout(resolve, ms));

export class Follower {
  /** handlers: onState(state), onStatus(kind, text), onAuthError(err); minRevision() for long-polls. */
  constructor(handlers) {
    this.h = handlers;
    this.mode = 'sse';
    this.stopped = true;
    this.ctrl = null;
  }

  start() {
    if (!this.stopped) return;
    this.stopped = false;
    this.loop();
  }

  stop() {
    this.stopped = true;
    if (this.ctrl) this.ctrl.abort();
  }

  async loop() {
    let backoff = 1000;
    while (!this.stopped) {
      this.ctrl = new AbortController();
      try {
        if (this.mode === 'sse') await this.events(this.ctrl.signal);
        else await this.longPoll(this.ctrl.signal);
        backoff = 1000;
      } catch (e) {
        if (this.stopped) return;
        if (e instanceof ApiError && e.status === 401) { this.stopped = true; this.h.onAuthError(e); return; }
        if (e instanceof ApiError && e.status === 404 && this.mode === 'sse') { this.mode = 'poll'; continue; }
        this.h.onStatus('offline', `reconnecting — ${describe(e)}`);
        await sleep(backoff);
        backoff = Math.min(2 * backoff, 15000);
      }
    }
  }

  async events(signal) {
    let res;
    try {
      res = await fetch('/dashboard/events', { headers: auth.headers({ Accept: 'text/event-stream' }), signal,
                                                cache: 'no-store' });
    } catch (e) {
      if (e && e.name === 'AbortError') throw e;
      throw new ApiError(0, { error: { type: 'network_error', message: `the service is unreachable (${e.message})` } });
    }
    if (!res.ok) throw await errorFrom(res, '/dashboard/events');
    this.h.onStatus('live', 'live');
    const reader = res.body.pipeThrough(new TextDecoderStream()).getReader();
    let buf = '';
    for (;;) {
      const { value, done } = await reader.read();
      if (done) return; // the server ends a stream after a while; reconnect
      buf += value.replace(/\r\n/g, '\n');
      let cut;
      while ((cut = buf.indexOf('\n\n')) >= 0) {
        const frame = buf.slice(0, cut);
        buf = buf.slice(cut + 2);
        let event = 'message';
        const data = [];
        for (const line of frame.split('\n')) {
          if (line.startsWith('event:')) event = line.slice(6).trim();
          else if (line.startsWith('data:')) data.push(line.slice(5).trimStart());
        }
        if (event === 'state' && data.length) this.h.onState(JSON.parse(data.join('\n')));
      }
    }
  }

  async longPoll(signal) {
    this.h.onStatus('polling', 'live (long-poll)');
    const est = await api(`/estimate?min_revision=${this.h.minRevision()}&wait=25`, { signal });
    this.h.onState({
      revision: est.data_revision, model_version: est.model_version, estimate_revision: est.revision,
      estimate_status: est.status, estimate_created_at: est.created_at, job_status: est.job ? est.job.status : null,
      model_versions: null, estimate: est,
    });
  }
}
