#!/usr/bin/env node
// Load test of `clipgrasp serve` (docs/viewer.md). Node built-ins only (fetch, net); Node >= 18.
//
//   node load.cjs <URL> [--clients 8] [--seconds 60] [--pid <server pid>] [--query "a red mug"]
//                       [--baseline-seconds S] [--slow-size PX] [--timeout-ms 60000]
//
// The clients run without a break for baseline + seconds: first a baseline (default seconds/2,
// at least 5 s) with the clients alone, then the run proper, for --seconds, with one extra "slow
// client" that asks for a full render (scene.sizes.full, with the query; --slow-size to change)
// over a raw socket and reads its body at 1 KiB per second the whole time. A request counts in
// the phase it started in. Each client loops: POST /api/render preview (scene.sizes.preview),
// POST /api/render full (scene.sizes.full) with the query, POST /api/query, and every 5th loop
// (staggered across clients) a malformed request that must answer its 4xx with a JSON
// {"error": ...}; each malformed case is also sent once at the start. Errors: any 5xx,
// connection failure, timeout (--timeout-ms) or unexpected status or body.
// "Bounded" (latencies_bounded_with_slow_client), beside the slow client: no request timed out,
// no silence between two answers over max(5 s, 2x the worst latency before it), and where there
// are enough samples (a long run), each kind's median within 2x + 1 s of the baseline's (each
// client's first loop is warm-up, not baseline) and at least half the baseline's throughput.
// With --pid: the server's VmRSS sampled every second (first, max, last).
// Prints one JSON object on stdout; exits 1 when there were errors, unbounded latencies, or
// the server's /api/health failed at the end.
'use strict';

const net = require('net');

function parseArgs(argv) {
  const o = { clients: 8, seconds: 60, pid: null, query: 'a red mug', baselineSeconds: null, slowSize: null, timeoutMs: 60000 };
  const pos = [];
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i], v = () => { if (i + 1 >= argv.length) die(`${a} needs a value`); return argv[++i]; };
    if (a === '--clients') o.clients = Math.max(1, parseInt(v(), 10));
    else if (a === '--seconds') o.seconds = Math.max(1, Number(v()));
    else if (a === '--pid') o.pid = parseInt(v(), 10);
    else if (a === '--query') o.query = v();
    else if (a === '--baseline-seconds') o.baselineSeconds = Math.max(0, Number(v()));
    else if (a === '--slow-size') o.slowSize = parseInt(v(), 10);
    else if (a === '--timeout-ms') o.timeoutMs = Number(v());
    else if (a.startsWith('--')) die(`unknown option ${a}`);
    else pos.push(a);
  }
  if (pos.length !== 1) die('usage: node load.cjs <URL> [--clients 8] [--seconds 60] [--pid <server pid>] [--query "a red mug"]');
  o.url = pos[0].replace(/\/+$/, '');
  if (o.baselineSeconds === null) o.baselineSeconds = Math.max(5, o.seconds / 2);
  return o;
}
function die(msg) { process.stderr.write(`load: ${msg}\n`); process.exit(2); }
const opt = parseArgs(process.argv.slice(2));
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

// ------------------------------------------------------------------ cameras
const vsub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const vnorm = (a) => { const l = Math.hypot(...a) || 1; return a.map((x) => x / l); };
const vcross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
function lookAt(eye, target, up) {
  const z = vnorm(vsub(eye, target)), x = vnorm(vcross(up, z)), y = vcross(z, x);
  return [[x[0], y[0], z[0], eye[0]], [x[1], y[1], z[1], eye[1]], [x[2], y[2], z[2], eye[2]], [0, 0, 0, 1]];
}
let scene = null, orbit = null;
function camera(longest) {
  const c0 = scene.cameras[0];
  const aspect = c0 ? c0.width / c0.height : 1;
  const [w, h] = aspect >= 1 ? [longest, Math.max(1, Math.round(longest / aspect))] : [Math.max(1, Math.round(longest * aspect)), longest];
  // a random pose on the orbit of the first training camera (no two requests alike)
  const { centre, up, e1, e2, radius, el } = orbit;
  const az = Math.random() * 2 * Math.PI, e = el + (Math.random() - 0.5) * 0.3;
  const d = [0, 1, 2].map((k) => radius * (Math.cos(e) * (Math.cos(az) * e1[k] + Math.sin(az) * e2[k]) + Math.sin(e) * up[k]));
  const eye = [centre[0] + d[0], centre[1] + d[1], centre[2] + d[2]];
  return { world_from_camera: lookAt(eye, centre, up), width: w, height: h, fov_x_deg: c0 ? c0.fov_x_deg : 50 };
}
function setupOrbit() {
  const a = scene.aabb, centre = [0, 1, 2].map((k) => (a.min[k] + a.max[k]) / 2);
  const up = vnorm(scene.up || [0, 0, 1]);
  const t = Math.abs(up[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
  const dt = t[0] * up[0] + t[1] * up[1] + t[2] * up[2];
  const e1 = vnorm([t[0] - dt * up[0], t[1] - dt * up[1], t[2] - dt * up[2]]), e2 = vcross(up, e1);
  let radius = Math.hypot(...vsub(a.max, a.min)), el = 0.6;
  const c0 = scene.cameras[0];
  if (c0) {
    const M = c0.world_from_camera, d = vsub([M[0][3], M[1][3], M[2][3]], centre);
    radius = Math.hypot(...d) || radius;
    el = Math.asin(Math.max(-1, Math.min(1, (d[0] * up[0] + d[1] * up[1] + d[2] * up[2]) / radius)));
  }
  orbit = { centre, up, e1, e2, radius, el };
}

// ------------------------------------------------------------------ statistics
// warmup: each client's first loop and the probe of malformed cases (all start in lockstep on an
// idle server); baseline: the clients alone after that; run: beside the slow client
const phases = { warmup: newStats(), baseline: newStats(), run: newStats() };
let tSlow = Infinity;      // when the slow client starts: requests started from then on are 'run'
const completions = [];    // end times of the run's requests (stall detection)
function newStats() { return { lat: {}, count: {}, errors: {}, errorSamples: [] }; }
function record(kind, tStart, err, warm) {
  const now = performance.now(), ms = now - tStart;
  const s = tStart >= tSlow ? phases.run : warm ? phases.warmup : phases.baseline;
  if (tStart >= tSlow) completions.push(now);
  s.count[kind] = (s.count[kind] || 0) + 1;
  (s.lat[kind] = s.lat[kind] || []).push(ms);
  if (err) {
    s.errors[kind] = (s.errors[kind] || 0) + 1;
    if (s.errorSamples.length < 20) s.errorSamples.push(`${kind}: ${err}`);
  }
}
function pct(sorted, p) { return sorted.length ? sorted[Math.min(sorted.length - 1, Math.floor(p * sorted.length))] : null; }
function summarise(s, seconds) {
  const out = {};
  for (const kind of Object.keys(s.count)) {
    const l = s.lat[kind].slice().sort((a, b) => a - b);
    out[kind] = {
      requests: s.count[kind], errors: s.errors[kind] || 0,
      per_s: +(s.count[kind] / seconds).toFixed(2),
      p50_ms: r1(pct(l, 0.5)), p95_ms: r1(pct(l, 0.95)), max_ms: r1(l[l.length - 1]),
    };
  }
  return out;
}
const r1 = (x) => (x === null || x === undefined ? null : Math.round(x * 10) / 10);

// ------------------------------------------------------------------ requests
async function timed(kind, path, body, expect, warm) {
  const t = performance.now();
  const ctl = new AbortController();
  const timer = setTimeout(() => ctl.abort(), opt.timeoutMs);
  let err = null;
  try {
    const init = { method: body === undefined ? 'GET' : 'POST', signal: ctl.signal };
    if (body !== undefined) {
      init.headers = { 'Content-Type': 'application/json' };
      init.body = typeof body === 'string' ? body : JSON.stringify(body);
    }
    const r = await fetch(opt.url + path, init);
    const buf = Buffer.from(await r.arrayBuffer());
    if (!expect(r.status)) {
      let msg = '';
      try { msg = JSON.parse(buf.toString()).error || ''; } catch (_) { msg = buf.subarray(0, 80).toString(); }
      err = `${path} ${r.status} ${msg}`.slice(0, 200);
    } else if (r.status === 200 && kind !== 'malformed') {
      const ct = r.headers.get('content-type') || '';
      if (path === '/api/render' && !(ct.startsWith('image/png') && buf.subarray(1, 4).toString() === 'PNG')) err = `${path}: not a PNG (${ct})`;
      if (path !== '/api/render' && !ct.startsWith('application/json')) err = `${path}: content-type ${ct}`;
    } else if (kind === 'malformed') {
      try { if (typeof JSON.parse(buf.toString()).error !== 'string') err = `${path} ${r.status}: no "error" field`; } catch (_) { err = `${path} ${r.status}: error body not JSON`; }
    }
  } catch (e) {
    err = ctl.signal.aborted ? `${path}: timeout after ${opt.timeoutMs} ms` : `${path}: ${e.cause ? e.cause.code || e.cause.message : e.message}`;
  } finally {
    clearTimeout(timer);
  }
  record(kind, t, err, warm);
}
const ok200 = (s) => s === 200;
const is4xx = (s) => s >= 400 && s < 500;
const MALFORMED = [
  ['/api/render', '{"camera": {"world_from_camera": [[1,0,0', (s) => s === 400],                  // broken JSON
  ['/api/render', () => JSON.stringify({ camera: { ...camera(100), width: 0 } }), (s) => s === 400],  // width out of range
  ['/api/render', () => JSON.stringify({ camera: { ...camera(100), fov_x_deg: 180 } }), (s) => s === 400],
  ['/api/query', '{"minus": "a mug"}', (s) => s === 400],                                           // no query
  ['/api/query', () => JSON.stringify({ query: 'x'.repeat(301) }), (s) => s === 400 || s === 422],  // text too long
  ['/api/nope', '{}', (s) => s === 404],                                                            // unknown path
  ['/api/render', undefined, (s) => s === 405],                                                     // GET of a POST route
  ['/api/query', () => JSON.stringify({ query: 'a', pad: 'y'.repeat(70 * 1024) }), (s) => s === 413], // body too large
];
let malformedIndex = 0;

async function client(id, until, withQuery) {
  let loop = 0;
  await sleep(Math.random() * 500); // do not start in lockstep
  while (performance.now() < until) {
    loop++;
    const warm = loop === 1;
    await timed('preview', '/api/render', { camera: camera(scene.sizes.preview) }, ok200, warm);
    if (performance.now() >= until) break;
    const full = { camera: camera(scene.sizes.full) };
    if (withQuery) full.query = { query: opt.query, minus: null, within: null, level: null, opacity: scene.opacity_modes[0] || 'product' };
    await timed('full', '/api/render', full, ok200, warm);
    if (performance.now() >= until) break;
    if (withQuery) await timed('query', '/api/query', { query: opt.query }, ok200, warm);
    // every 5th loop, client i first on its loop 5 - i % 5 (a short run still sees some)
    if ((loop + id) % 5 === 0 && performance.now() < until) {
      const [path, body, expect] = MALFORMED[malformedIndex++ % MALFORMED.length];
      await timed('malformed', path, typeof body === 'function' ? body() : body, (s) => is4xx(s) && expect(s));
    }
  }
}

// ------------------------------------------------------------------ the slow client
// A raw socket: sends a render request, then reads the answer 1 KiB per second (paused socket:
// once Node's buffer is full, TCP backpressure holds the server's writes).
function slowClient(until) {
  const st = { requests: 0, bytes_read: 0, responses_completed: 0, status: null, closed_by_server: false, closed_after_s: null, error: null };
  const u = new URL(opt.url);
  const size = opt.slowSize || scene.sizes.full;
  st.size = size;
  const t0 = performance.now();
  let sock = null, timer = null, expected = null, got = 0, header = Buffer.alloc(0), inBody = false;
  const start = () => {
    const body = JSON.stringify({ camera: camera(size), query: scene.features ? { query: opt.query } : undefined });
    const s = net.connect({ host: u.hostname, port: Number(u.port) || 80 });
    sock = s;
    s.on('error', (e) => { st.error = e.code || e.message; });
    s.on('close', () => {
      if (!s.closedByUs && performance.now() < until && !st.closed_by_server) {
        st.closed_by_server = true;
        st.closed_after_s = r1((performance.now() - t0) / 1000);
      }
    });
    sock.write(`POST /api/render HTTP/1.1\r\nHost: ${u.host}\r\nContent-Type: application/json\r\nContent-Length: ${Buffer.byteLength(body)}\r\nConnection: keep-alive\r\n\r\n${body}`);
    st.requests++;
    sock.pause();
    header = Buffer.alloc(0); inBody = false; got = 0; expected = null;
  };
  const tick = () => {
    if (!sock || sock.destroyed) return;
    // one KiB a second (the header in as many reads as it takes)
    let budget = 1024;
    while (budget > 0) {
      const chunk = sock.read(Math.min(budget, sock.readableLength || budget)) || null;
      if (!chunk) { sock.read(0); break; }
      budget -= chunk.length;
      st.bytes_read += chunk.length;
      if (!inBody) {
        header = Buffer.concat([header, chunk]);
        const end = header.indexOf('\r\n\r\n');
        if (end >= 0) {
          const head = header.subarray(0, end).toString();
          st.status = Number(head.split(' ')[1]);
          const m = /content-length:\s*(\d+)/i.exec(head);
          expected = m ? Number(m[1]) : null;
          got = header.length - end - 4;
          inBody = true;
        }
      } else {
        got += chunk.length;
      }
      if (inBody && expected !== null && got >= expected) {
        st.responses_completed++;
        sock.closedByUs = true;
        sock.destroy();
        if (performance.now() < until) start();
        return;
      }
    }
  };
  start();
  timer = setInterval(tick, 1000);
  return {
    stats: st,
    stop() { clearInterval(timer); if (sock) { sock.closedByUs = true; sock.destroy(); } st.open_at_end = !st.closed_by_server; },
  };
}

// ------------------------------------------------------------------ RSS
function rssKiB(pid) {
  try {
    const m = /VmRSS:\s*(\d+)\s*kB/.exec(require('fs').readFileSync(`/proc/${pid}/status`, 'utf8'));
    return m ? Number(m[1]) : null;
  } catch (_) { return null; }
}

async function main() {
  const t = performance.now();
  try {
    const r = await fetch(opt.url + '/api/scene');
    if (!r.ok) die(`GET /api/scene: ${r.status}`);
    scene = await r.json();
  } catch (e) { die(`GET /api/scene: ${e.cause ? e.cause.code || e.cause.message : e.message}`); }
  scene.sizes = scene.sizes || { full: 400, preview: 100, max: 1024 };
  scene.opacity_modes = scene.opacity_modes || ['product'];
  setupOrbit();
  const withQuery = !!scene.features;

  const rss = [];
  let rssTimer = null;
  if (opt.pid) {
    const s = () => { const v = rssKiB(opt.pid); if (v !== null) rss.push(v); };
    s();
    rssTimer = setInterval(s, 1000);
  }

  // the clients, without a break: alone for the baseline, then beside the slow client
  const tStart = performance.now();
  const tRun = tStart + opt.baselineSeconds * 1000;
  const until = tRun + opt.seconds * 1000;
  tSlow = tRun;
  let slow = null;
  const slowTimer = setTimeout(() => { slow = slowClient(until); }, tRun - performance.now());
  // every malformed case once at the start, beside the clients
  const probe = (async () => {
    for (const [path, body, expect] of MALFORMED) {
      await timed('malformed', path, typeof body === 'function' ? body() : body, (s) => is4xx(s) && expect(s), true);
    }
  })();
  await Promise.all(Array.from({ length: opt.clients }, (_, i) => client(i, until, withQuery)).concat([probe]));
  clearTimeout(slowTimer);
  if (!slow) slow = slowClient(until);
  const tEnd = performance.now();
  const runSeconds = opt.seconds, baseSeconds = opt.baselineSeconds;
  let maxGap = 0;
  for (let i = 0, prev = tRun; i <= completions.length; i++) {
    const t = i < completions.length ? completions[i] : Math.max(prev, Math.min(tEnd, until));
    maxGap = Math.max(maxGap, t - prev);
    prev = t;
  }
  // is the server still answering with the slow client still connected?
  let health = null;
  try { const r = await fetch(opt.url + '/api/health'); health = r.status === 200 ? (await r.json()).ok === true : r.status; } catch (e) { health = `failed: ${e.cause ? e.cause.code : e.message}`; }
  slow.stop();
  if (rssTimer) clearInterval(rssTimer);

  const warmup = summarise(phases.warmup, Math.max(baseSeconds, 1e-3));
  const base = summarise(phases.baseline, Math.max(baseSeconds, 1e-3));
  const run = summarise(phases.run, runSeconds);
  // bounded, beside the slow client: no request at the timeout; the server never silent for long
  // (no gap between two answers over max(5 s, 2x the worst latency before the slow client));
  // where both phases have MIN_SAMPLES of a kind, its median within 2x the baseline's + 1 s;
  // where both have MIN_SAMPLES requests, at least half the baseline's requests per second.
  // A short run (a saturated 2-core server answers a few requests a second) gets only the first two.
  const MIN_SAMPLES = 8;
  const bounded = {};
  let worstBefore = 0;
  for (const st of [warmup, base]) for (const k of Object.values(st)) worstBefore = Math.max(worstBefore, k.max_ms || 0);
  for (const kind of Object.keys(run)) {
    if (kind === 'malformed') continue; // a correctness check, cheap
    const b = base[kind];
    const comparable = !!b && b.requests >= MIN_SAMPLES && run[kind].requests >= MIN_SAMPLES;
    const limit = comparable ? 2 * b.p50_ms + 1000 : null;
    bounded[kind] = { p50_ms: run[kind].p50_ms, baseline_p50_ms: b ? b.p50_ms : null, max_ms: run[kind].max_ms,
      compared: comparable, limit_ms: limit !== null ? r1(limit) : null,
      ok: run[kind].max_ms < opt.timeoutMs && (limit === null || run[kind].p50_ms <= limit) };
  }
  // (the malformed ones are cheap: not counted here)
  const rate = (...sts) => sts.reduce((n, st) => n + Object.entries(st).reduce((m, [kind, k]) => m + (kind === 'malformed' ? 0 : k.requests), 0), 0);
  const baseRate = rate(warmup, base) / Math.max(baseSeconds, 1e-3), runRate = rate(run) / runSeconds;
  const rateComparable = rate(warmup, base) >= MIN_SAMPLES && rate(run) >= MIN_SAMPLES;
  bounded.throughput = { per_s: r1(runRate), baseline_per_s: r1(baseRate), compared: rateComparable,
    ok: !rateComparable || runRate >= 0.5 * baseRate };
  const gapLimit = Math.max(5000, 2 * worstBefore);
  bounded.answers = { max_gap_ms: r1(maxGap), limit_ms: r1(gapLimit), ok: maxGap <= gapLimit };

  const errorsTotal = [phases.warmup, phases.baseline, phases.run].reduce((n, s) => n + Object.values(s.errors).reduce((a, b) => a + b, 0), 0);
  const allBounded = Object.values(bounded).every((b) => b.ok);
  const out = {
    ok: errorsTotal === 0 && allBounded && health === true,
    url: opt.url, clients: opt.clients, seconds: opt.seconds, baseline_seconds: opt.baselineSeconds, query: withQuery ? opt.query : null,
    sizes: { preview: scene.sizes.preview, full: scene.sizes.full, slow: slow.stats.size },
    run: run, baseline: base, warmup,
    errors: errorsTotal,
    error_samples: phases.warmup.errorSamples.concat(phases.baseline.errorSamples, phases.run.errorSamples).slice(0, 20),
    slow_client: slow.stats,
    slow_client_active_s: r1((tEnd - tRun) / 1000),
    latencies_bounded_with_slow_client: allBounded,
    bounded,
    health_after: health,
    total_s: r1((performance.now() - t) / 1000),
  };
  if (opt.pid) {
    out.rss_mib = rss.length ? { first: r1(rss[0] / 1024), max: r1(Math.max(...rss) / 1024), last: r1(rss[rss.length - 1] / 1024), samples: rss.length } : null;
    if (!rss.length) out.rss_error = `no /proc/${opt.pid}/status`;
  }
  process.stdout.write(JSON.stringify(out) + '\n');
  process.exit(out.ok ? 0 : 1);
}
main().catch((e) => { process.stderr.write(`load: ${e.stack || e}\n`); process.exit(1); });
