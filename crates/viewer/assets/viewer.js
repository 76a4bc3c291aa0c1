// clipgrasp viewer: the browser side of `clipgrasp serve` (docs/viewer.md).
// Plain ES2020 + WebGL 1, no library. The browser owns an orbit camera and asks the server for
// PNG renders at it; the grounded points, box, centroid, gripper and path are drawn over the
// render by WebGL with the same pinhole camera the server uses.
'use strict';
(() => {
  // ---------------------------------------------------------------- state & test hooks
  const state = {
    ready: false,        // scene loaded and the first full image drawn
    frames: 0,           // images drawn
    fullFrames: 0,       // full-size images drawn
    lastOverlay: false,  // the last image drawn was rendered with a query
    lastKind: null,      // "full" | "preview": kind of the last image drawn
    pointsDrawn: 0,      // GL points in the current overlay
    boxDrawn: false,
    gripperDrawn: false,
    busy: false,         // a query / grasp / send request is in flight
    renders: 0,          // render requests sent
    dropped: 0,          // stale render answers not drawn
    errors: 0,           // API errors shown in #status
    status: '',
    history: 0,
    scene: null,
  };
  const viewer = { state };
  window.viewer = viewer;

  const $ = (id) => document.getElementById(id);
  const el = {
    viewport: $('viewport'), image: $('image'), gl: $('gl'), form: $('queryform'),
    query: $('query'), minus: $('minus'), within: $('within'), opacity: $('opacity'),
    level: $('level'), ask: $('ask'), grasp: $('grasp'), send: $('send'), view: $('view'),
    reset: $('reset'), status: $('status'), history: $('history'), cbgrad: $('cbgrad'),
    cbmin: $('cbmin'), cbmax: $('cbmax'), runname: $('runname'),
  };
  const VIEW_CSS = 600; // longest side of the view, CSS pixels

  function setStatus(text, kind) {
    state.status = text;
    el.status.textContent = text;
    el.status.className = kind || '';
  }
  function showError(what, msg) {
    state.errors += 1;
    setStatus(`${what}: ${msg}`, 'error');
  }

  // ---------------------------------------------------------------- small vector math
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const add = (a, b) => [a[0] + b[0], a[1] + b[1], a[2] + b[2]];
  const scale = (a, s) => [a[0] * s, a[1] * s, a[2] * s];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const norm = (a) => Math.hypot(a[0], a[1], a[2]);
  const normalize = (a) => { const l = norm(a) || 1; return [a[0] / l, a[1] / l, a[2] / l]; };
  const clamp = (x, lo, hi) => Math.min(hi, Math.max(lo, x));

  // Turbo colormap (Google's polynomial approximation), t in [0, 1] -> [r, g, b] in [0, 1].
  function turbo(t) {
    t = clamp(t, 0, 1);
    const r = 0.13572138 + t * (4.61539260 + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    const g = 0.09140261 + t * (2.19418839 + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    const b = 0.10667330 + t * (12.64194608 + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    return [clamp(r, 0, 1), clamp(g, 0, 1), clamp(b, 0, 1)];
  }
  {
    const stops = [];
    for (let i = 0; i <= 16; i++) {
      const c = turbo(i / 16).map((v) => Math.round(v * 255));
      stops.push(`rgb(${c[0]},${c[1]},${c[2]}) ${(i / 16 * 100).toFixed(1)}%`);
    }
    el.cbgrad.style.background = `linear-gradient(to right, ${stops.join(', ')})`;
  }

  // ---------------------------------------------------------------- the orbit camera
  // eye = target + radius * (cos(el) (cos(az) e1 + sin(az) e2) + sin(el) up)
  const cam = {
    up: [0, 0, 1], e1: [1, 0, 0], e2: [0, 1, 0],
    target: [0, 0, 0], az: 0, el: 0.5, radius: 1,
    fovX: 50, aspect: 1, // width / height of the chosen training camera
    sceneSize: 1,
  };
  const EL_LIMIT = 89 * Math.PI / 180;

  function setUp(up) {
    cam.up = normalize(up);
    // any unit vector not parallel to up, then an orthonormal basis (e1, e2, up)
    const a = Math.abs(cam.up[0]) < 0.9 ? [1, 0, 0] : [0, 1, 0];
    cam.e1 = normalize(sub(a, scale(cam.up, dot(a, cam.up))));
    cam.e2 = cross(cam.up, cam.e1);
  }
  function eye() {
    const ce = Math.cos(cam.el), se = Math.sin(cam.el);
    const dir = add(add(scale(cam.e1, ce * Math.cos(cam.az)), scale(cam.e2, ce * Math.sin(cam.az))), scale(cam.up, se));
    return add(cam.target, scale(dir, cam.radius));
  }
  // Row-major 4x4 world_from_camera (OpenGL convention: camera looks down -Z, +Y up, +X right).
  function worldFromCamera() {
    const e = eye();
    const z = normalize(sub(e, cam.target));
    const x = normalize(cross(cam.up, z));
    const y = cross(z, x);
    return [
      [x[0], y[0], z[0], e[0]],
      [x[1], y[1], z[1], e[1]],
      [x[2], y[2], z[2], e[2]],
      [0, 0, 0, 1],
    ];
  }
  function setFromTraining(c, aabb) {
    const M = c.world_from_camera;
    const o = [M[0][3], M[1][3], M[2][3]];
    const fwd = normalize([-M[0][2], -M[1][2], -M[2][2]]);
    const centre = scale(add(aabb.min, aabb.max), 0.5);
    let t = dot(sub(centre, o), fwd);
    const minT = 0.05 * Math.max(norm(sub(centre, o)), cam.sceneSize);
    if (!(t > minT)) t = minT; // the centre is behind (or at) the camera: keep a target ahead of it
    cam.target = add(o, scale(fwd, t));
    const d = sub(o, cam.target);
    cam.radius = Math.max(norm(d), 1e-6);
    cam.el = clamp(Math.asin(clamp(dot(d, cam.up) / cam.radius, -1, 1)), -EL_LIMIT, EL_LIMIT);
    cam.az = Math.atan2(dot(d, cam.e2), dot(d, cam.e1));
    cam.fovX = c.fov_x_deg;
    cam.aspect = c.width / c.height;
  }
  function imageSize(longest) {
    if (cam.aspect >= 1) return [longest, Math.max(1, Math.round(longest / cam.aspect))];
    return [Math.max(1, Math.round(longest * cam.aspect)), longest];
  }
  function cameraBody(longest) {
    const [w, h] = imageSize(longest);
    return { world_from_camera: worldFromCamera(), width: w, height: h, fov_x_deg: cam.fovX };
  }

  // ---------------------------------------------------------------- layout
  let fullSize = 400, previewSize = 100;
  function layout() {
    const [w, h] = cam.aspect >= 1 ? [VIEW_CSS, Math.round(VIEW_CSS / cam.aspect)] : [Math.round(VIEW_CSS * cam.aspect), VIEW_CSS];
    el.viewport.style.width = `${w}px`;
    el.viewport.style.height = `${h}px`;
    document.getElementById('colorbar').style.width = `${Math.max(w, 300)}px`;
    const [iw, ih] = imageSize(fullSize);
    if (el.image.width !== iw || el.image.height !== ih) { el.image.width = iw; el.image.height = ih; }
    const dpr = window.devicePixelRatio || 1;
    const gw = Math.round(w * dpr), gh = Math.round(h * dpr);
    if (el.gl.width !== gw || el.gl.height !== gh) { el.gl.width = gw; el.gl.height = gh; }
    drawGL();
  }

  // ---------------------------------------------------------------- API
  class ApiError extends Error {}
  async function api(path, body) {
    let resp;
    try {
      resp = await fetch(path, body === undefined ? { cache: 'no-store' } : {
        method: 'POST', headers: { 'Content-Type': 'application/json' }, body: JSON.stringify(body),
      });
    } catch (e) {
      throw new ApiError(`connection failed (${e.message || e})`);
    }
    if (!resp.ok) {
      let msg = `HTTP ${resp.status}`;
      try {
        const j = await resp.json();
        if (j && typeof j.error === 'string') msg = `${j.error} (${resp.status})`;
      } catch (_) { /* not JSON */ }
      throw new ApiError(msg);
    }
    return resp;
  }

  // ---------------------------------------------------------------- the query
  let current = null;      // {q, display, grasp, li}: the query shown now
  function formQuery() {
    const text = el.query.value.trim();
    if (!text) return null;
    const opt = (v) => { const t = v.trim(); return t ? t : null; };
    const lv = el.level.value;
    return {
      query: text,
      minus: opt(el.minus.value),
      within: opt(el.within.value),
      level: lv === 'auto' ? null : Number(lv),
      opacity: el.opacity.value || null,
    };
  }
  function setForm(q) {
    el.query.value = q.query;
    el.minus.value = q.minus || '';
    el.within.value = q.within || '';
    el.level.value = q.level === null || q.level === undefined ? 'auto' : String(q.level);
    if (q.opacity) el.opacity.value = q.opacity;
  }
  const sameQuery = (a, b) => a && b && a.query === b.query && a.minus === b.minus &&
    a.within === b.within && a.level === b.level && a.opacity === b.opacity;
  function describe(q) {
    let s = q.query;
    if (q.minus) s += ` − ${q.minus}`;
    if (q.within) s += ` within ${q.within}`;
    return s;
  }

  // ---------------------------------------------------------------- rendering requests
  // One request in flight per kind. `poseVersion` counts changes of what the image shows
  // (camera or query); an answer older than the image on screen is dropped, and when the pose
  // moved while a request was out, the newest pose is sent when its answer arrives.
  let poseVersion = 0;
  let drawn = { version: -1, full: false };
  const kinds = {
    preview: { inFlight: false, pending: false, sentVersion: -1 },
    full: { inFlight: false, pending: false, sentVersion: -1 },
  };
  const ctx2d = el.image.getContext('2d');
  let fullTimer = null;

  function poseChanged() {
    poseVersion += 1;
    drawGL();
  }
  function requestRender(kind) {
    const k = kinds[kind];
    if (k.inFlight) { k.pending = true; return; }
    if (kind === 'full' && drawn.version === poseVersion && drawn.full) return;
    sendRender(kind);
  }
  function scheduleFull(ms) {
    if (fullTimer) clearTimeout(fullTimer);
    fullTimer = setTimeout(() => { fullTimer = null; requestRender('full'); }, ms);
  }
  async function sendRender(kind) {
    const k = kinds[kind];
    const version = poseVersion;
    const q = current ? current.q : null;
    const body = { camera: cameraBody(kind === 'full' ? fullSize : previewSize) };
    if (q) body.query = q;
    k.inFlight = true; k.pending = false; k.sentVersion = version;
    state.renders += 1;
    try {
      const resp = await api('/api/render', body);
      const blob = await resp.blob();
      const bmp = await decode(blob);
      const isFull = kind === 'full';
      // stale: an image of a newer pose is on screen, or a full one of this pose
      if (version < drawn.version || (version === drawn.version && drawn.full && !isFull)) {
        state.dropped += 1;
      } else {
        ctx2d.imageSmoothingEnabled = true;
        ctx2d.imageSmoothingQuality = 'high';
        ctx2d.clearRect(0, 0, el.image.width, el.image.height);
        ctx2d.drawImage(bmp, 0, 0, el.image.width, el.image.height);
        drawn = { version, full: isFull };
        state.frames += 1;
        state.lastKind = kind;
        state.lastOverlay = !!q;
        if (isFull) state.fullFrames += 1;
        colorbar(q ? resp.headers : null);
        if (isFull && !state.ready) markReady();
      }
      if (bmp.close) bmp.close();
    } catch (e) {
      showError('render', e.message || String(e));
    } finally {
      k.inFlight = false;
    }
    if (k.pending) {
      k.pending = false;
      // a preview is only worth it while the camera still moves (a full one is on its way otherwise)
      const moving = kind !== 'preview' || drag !== null || fullTimer !== null;
      if (k.sentVersion !== poseVersion && moving) sendRender(kind);
      else if (kind === 'full') requestRender('full');
    }
  }
  function decode(blob) {
    if (window.createImageBitmap) return createImageBitmap(blob);
    return new Promise((resolve, reject) => {
      const img = new Image();
      const url = URL.createObjectURL(blob);
      img.onload = () => { URL.revokeObjectURL(url); resolve(img); };
      img.onerror = () => { URL.revokeObjectURL(url); reject(new Error('bad PNG')); };
      img.src = url;
    });
  }
  function colorbar(headers) {
    const f = (name) => {
      const v = headers && headers.get(name);
      const x = v === null || v === undefined ? NaN : Number(v);
      return Number.isFinite(x) ? x.toFixed(3) : '–';
    };
    el.cbmin.textContent = f('X-Relevancy-Min');
    el.cbmax.textContent = f('X-Relevancy-Max');
    const lvl = headers && headers.get('X-Level');
    el.cbgrad.title = lvl !== null && lvl !== undefined && lvl !== '' ? `relevancy (level ${lvl})` : 'relevancy';
  }
  function markReady() {
    state.ready = true;
    document.body.dataset.ready = '1';
  }

  // ---------------------------------------------------------------- WebGL overlay
  const gl = el.gl.getContext('webgl', { alpha: true, premultipliedAlpha: true, antialias: true, preserveDrawingBuffer: true });
  let prog = null;
  const buffers = { points: null, box: null, centroid: null, gripper: null, path: null };
  const counts = { points: 0, box: 0, centroid: 0, gripper: 0, path: 0 };
  if (gl) {
    // offset: a shift in NDC (thick lines are drawn as a few shifted copies of 1 px lines)
    const vs = `attribute vec3 pos; attribute vec3 color; uniform mat4 mvp; uniform float size; uniform vec2 offset;
      varying vec3 vColor; void main() { vec4 p = mvp * vec4(pos, 1.0); p.xy += offset * p.w; gl_Position = p;
      gl_PointSize = size; vColor = color; }`;
    const fs = `precision mediump float; varying vec3 vColor; uniform float round;
      void main() { if (round > 0.5) { vec2 d = gl_PointCoord - vec2(0.5); if (dot(d, d) > 0.25) discard; }
      gl_FragColor = vec4(vColor, 1.0); }`;
    const compile = (type, src) => {
      const s = gl.createShader(type); gl.shaderSource(s, src); gl.compileShader(s);
      if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
      return s;
    };
    try {
      prog = gl.createProgram();
      gl.attachShader(prog, compile(gl.VERTEX_SHADER, vs));
      gl.attachShader(prog, compile(gl.FRAGMENT_SHADER, fs));
      gl.linkProgram(prog);
      if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
      prog.pos = gl.getAttribLocation(prog, 'pos');
      prog.color = gl.getAttribLocation(prog, 'color');
      prog.mvp = gl.getUniformLocation(prog, 'mvp');
      prog.size = gl.getUniformLocation(prog, 'size');
      prog.round = gl.getUniformLocation(prog, 'round');
      prog.offset = gl.getUniformLocation(prog, 'offset');
      for (const k of Object.keys(buffers)) buffers[k] = gl.createBuffer();
    } catch (e) {
      prog = null;
      setStatus(`WebGL overlay unavailable: ${e.message}`, 'error');
    }
  }
  // interleaved [x, y, z, r, g, b] per vertex
  function upload(name, verts) {
    counts[name] = verts.length / 6;
    if (!prog) return;
    gl.bindBuffer(gl.ARRAY_BUFFER, buffers[name]);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array(verts), gl.STATIC_DRAW);
  }
  const finite3 = (p) => Array.isArray(p) && p.length >= 3 && Number.isFinite(p[0]) && Number.isFinite(p[1]) && Number.isFinite(p[2]);
  function setDisplay(d) {
    const pts = [], box = [], cen = [];
    if (d && Array.isArray(d.points)) {
      let [lo, hi] = Array.isArray(d.range) ? d.range : [0, 1];
      if (!(hi > lo)) { hi = lo + 1e-6; }
      // most relevant first in the answer: draw it last so it lies on top
      for (let i = d.points.length - 1; i >= 0; i--) {
        const p = d.points[i];
        if (!finite3(p)) continue;
        const c = turbo((p[3] - lo) / (hi - lo));
        pts.push(p[0], p[1], p[2], c[0], c[1], c[2]);
      }
    }
    if (d && Array.isArray(d.box) && d.box.length === 8 && d.box.every(finite3)) {
      for (let i = 0; i < 8; i++) {
        for (let b = 1; b < 8; b <<= 1) {
          const j = i ^ b;
          if (j > i) box.push(...d.box[i].slice(0, 3), 1, 1, 0.2, ...d.box[j].slice(0, 3), 1, 1, 0.2);
        }
      }
    }
    if (d && finite3(d.centroid)) cen.push(...d.centroid.slice(0, 3), 1, 0.15, 0.85);
    upload('points', pts); upload('box', box); upload('centroid', cen);
    state.pointsDrawn = counts.points;
    state.boxDrawn = counts.box === 24;
    drawGL();
  }
  function setGripper(d) {
    const seg = [], path = [];
    if (d && Array.isArray(d.gripper)) {
      for (const s of d.gripper) {
        if (Array.isArray(s) && s.length === 2 && finite3(s[0]) && finite3(s[1])) {
          seg.push(...s[0].slice(0, 3), 1, 0.6, 0, ...s[1].slice(0, 3), 1, 0.6, 0);
        }
      }
    }
    if (d && Array.isArray(d.path)) {
      for (const p of d.path) if (finite3(p)) path.push(p[0], p[1], p[2], 0.1, 0.9, 1);
    }
    upload('gripper', seg); upload('path', path);
    state.gripperDrawn = counts.gripper > 0;
    drawGL();
  }
  // column-major (GL) clip_from_world of the current camera
  function mvp() {
    const M = worldFromCamera();
    // camera_from_world = [R^T, -R^T t]
    const V = [[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 1]];
    for (let r = 0; r < 3; r++) {
      for (let c = 0; c < 3; c++) V[r][c] = M[c][r];
      V[r][3] = -(M[0][r] * M[0][3] + M[1][r] * M[1][3] + M[2][r] * M[2][3]);
    }
    // pinhole: fx = fy = (w/2)/tan(fovx/2), principal point at the centre, image v down
    const tx = Math.tan(cam.fovX * Math.PI / 360);
    const sx = 1 / tx, sy = cam.aspect / tx;
    const near = Math.max(1e-4, 1e-3 * cam.sceneSize), far = 100 * (cam.radius + cam.sceneSize);
    const P = [
      [sx, 0, 0, 0],
      [0, sy, 0, 0],
      [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)],
      [0, 0, -1, 0],
    ];
    const out = new Float32Array(16);
    for (let r = 0; r < 4; r++) {
      for (let c = 0; c < 4; c++) {
        let s = 0;
        for (let k = 0; k < 4; k++) s += P[r][k] * V[k][c];
        out[c * 4 + r] = s;
      }
    }
    return out;
  }
  function drawGL() {
    if (!gl) return;
    gl.viewport(0, 0, el.gl.width, el.gl.height);
    gl.clearColor(0, 0, 0, 0);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    if (!prog) return;
    gl.useProgram(prog);
    gl.uniformMatrix4fv(prog.mvp, false, mvp());
    gl.disable(gl.DEPTH_TEST);
    gl.enableVertexAttribArray(prog.pos);
    gl.enableVertexAttribArray(prog.color);
    const dpr = window.devicePixelRatio || 1;
    const draw = (name, mode, size, round, colorOverride) => {
      if (!counts[name]) return;
      gl.bindBuffer(gl.ARRAY_BUFFER, buffers[name]);
      gl.vertexAttribPointer(prog.pos, 3, gl.FLOAT, false, 24, 0);
      if (colorOverride) {
        gl.disableVertexAttribArray(prog.color);
        gl.vertexAttrib3f(prog.color, ...colorOverride);
      } else {
        gl.enableVertexAttribArray(prog.color);
        gl.vertexAttribPointer(prog.color, 3, gl.FLOAT, false, 24, 12);
      }
      gl.uniform1f(prog.size, size * dpr);
      gl.uniform1f(prog.round, round ? 1 : 0);
      const lines = mode === gl.LINES || mode === gl.LINE_STRIP;
      // lines `size` px thick: shifted copies (WebGL lines are 1 px wide almost everywhere)
      const n = lines ? Math.max(1, Math.round(size * dpr)) : 1;
      const px = 2 / el.gl.width, py = 2 / el.gl.height;
      for (let i = 0; i < n; i++) {
        for (let j = 0; j < n; j++) {
          gl.uniform2f(prog.offset, (i - (n - 1) / 2) * px, (j - (n - 1) / 2) * py);
          gl.drawArrays(mode, 0, counts[name]);
        }
      }
      gl.uniform2f(prog.offset, 0, 0);
    };
    draw('points', gl.POINTS, 4, true);
    draw('box', gl.LINES, 2, false);
    draw('centroid', gl.POINTS, 15, true, [0, 0, 0]);
    draw('centroid', gl.POINTS, 11, true);
    draw('path', gl.LINE_STRIP, 2, false);
    draw('path', gl.POINTS, 5, true);
    draw('gripper', gl.LINES, 3, false);
  }

  // ---------------------------------------------------------------- pointer / wheel
  let drag = null;
  el.gl.addEventListener('pointerdown', (ev) => {
    if (!state.scene || ev.button !== 0) return;
    drag = { id: ev.pointerId, x: ev.clientX, y: ev.clientY, pan: ev.shiftKey };
    try { el.gl.setPointerCapture(ev.pointerId); } catch (_) { /* synthetic pointer */ }
    el.gl.classList.add('dragging');
    if (fullTimer) { clearTimeout(fullTimer); fullTimer = null; }
    ev.preventDefault();
  });
  el.gl.addEventListener('pointermove', (ev) => {
    if (!drag || ev.pointerId !== drag.id) return;
    const dx = ev.clientX - drag.x, dy = ev.clientY - drag.y;
    if (dx === 0 && dy === 0) return;
    drag.x = ev.clientX; drag.y = ev.clientY;
    const hCss = el.viewport.clientHeight || VIEW_CSS, wCss = el.viewport.clientWidth || VIEW_CSS;
    if (drag.pan || ev.shiftKey) {
      const M = worldFromCamera();
      const x = [M[0][0], M[1][0], M[2][0]], y = [M[0][1], M[1][1], M[2][1]];
      // world size of one CSS pixel at the target's depth
      const px = 2 * cam.radius * Math.tan(cam.fovX * Math.PI / 360) / wCss;
      cam.target = add(cam.target, add(scale(x, -dx * px), scale(y, dy * px)));
    } else {
      cam.az -= dx / wCss * 2 * Math.PI * 0.5;
      cam.el = clamp(cam.el + dy / hCss * Math.PI * 0.5, -EL_LIMIT, EL_LIMIT);
    }
    poseChanged();
    requestRender('preview');
  });
  const endDrag = (ev) => {
    if (!drag || ev.pointerId !== drag.id) return;
    drag = null;
    el.gl.classList.remove('dragging');
    try { el.gl.releasePointerCapture(ev.pointerId); } catch (_) { /* already released */ }
    scheduleFull(0);
  };
  el.gl.addEventListener('pointerup', endDrag);
  el.gl.addEventListener('pointercancel', endDrag);
  el.gl.addEventListener('wheel', (ev) => {
    if (!state.scene) return;
    ev.preventDefault();
    const dy = ev.deltaMode === 1 ? ev.deltaY * 16 : ev.deltaMode === 2 ? ev.deltaY * 400 : ev.deltaY;
    cam.radius = clamp(cam.radius * Math.exp(dy * 0.001), 1e-3 * cam.sceneSize, 50 * cam.sceneSize);
    poseChanged();
    requestRender('preview');
    scheduleFull(150);
  }, { passive: false });

  // ---------------------------------------------------------------- query / grasp / send
  function setBusy(b) {
    state.busy = b;
    el.ask.disabled = b || !(state.scene && state.scene.features);
    el.grasp.disabled = b || !(state.scene && state.scene.grasp && state.scene.features);
    el.send.disabled = b || !(state.scene && state.scene.robot);
  }
  async function ask() {
    if (state.busy || !state.scene) return;
    const q = formQuery();
    if (!q) { showError('query', 'type a query first'); return; }
    setBusy(true);
    setStatus(`grounding “${describe(q)}”…`, 'busy');
    try {
      const j = await (await api('/api/query', q)).json();
      const d = j.display || {};
      current = { q, display: d, grasp: null, li: null };
      setDisplay(d);
      setGripper(null);
      addHistory(current);
      const n = Array.isArray(d.points) ? d.points.length : 0;
      const ms = Number.isFinite(j.elapsed_ms) ? ` in ${Math.round(j.elapsed_ms)} ms` : '';
      const lvl = Number.isInteger(d.level) && state.scene.levels[d.level] ? `, level ${state.scene.levels[d.level]}` : '';
      setStatus(d.box ? `“${describe(q)}”: ${n} points${lvl}${ms}` : `“${describe(q)}”: nothing grounded${ms}`);
      poseChanged();
      requestRender('full');
    } catch (e) {
      showError('query', e.message || String(e));
    } finally {
      setBusy(false);
    }
  }
  async function planGrasp() {
    if (state.busy || !state.scene) return;
    const q = formQuery() || (current && current.q);
    if (!q) { showError('grasp', 'type a query first'); return; }
    setBusy(true);
    setStatus(`planning a grasp for “${describe(q)}”…`, 'busy');
    try {
      const j = await (await api('/api/grasp', q)).json();
      const d = j.display || null;
      if (current && sameQuery(current.q, q)) current.grasp = d;
      setGripper(d);
      const summary = typeof j.summary === 'string' ? j.summary : '';
      const target = typeof j.target === 'string' && !summary.includes(j.target) ? j.target : '';
      setStatus([summary, target].filter(Boolean).join('\n') || 'grasp planned');
    } catch (e) {
      setGripper(null);
      showError('grasp', e.message || String(e));
    } finally {
      setBusy(false);
    }
  }
  async function sendRobot() {
    if (state.busy || !state.scene || !state.scene.robot) return;
    const q = formQuery() || (current && current.q);
    if (!q) { showError('send', 'type a query first'); return; }
    setBusy(true);
    setStatus(`sent “${describe(q)}” to the robot, waiting for its status…`, 'busy');
    try {
      const j = await (await api('/api/send', q)).json();
      setStatus(`robot: ${j.status || JSON.stringify(j)}`);
    } catch (e) {
      showError('send', e.message || String(e));
    } finally {
      setBusy(false);
    }
  }
  function addHistory(entry) {
    // a query answered again replaces its old entry
    for (const li of Array.from(el.history.children)) {
      if (li._entry && sameQuery(li._entry.q, entry.q)) li.remove();
    }
    const li = document.createElement('li');
    li._entry = entry;
    entry.li = li;
    li.textContent = describe(entry.q);
    const meta = document.createElement('span');
    meta.className = 'meta';
    meta.textContent = [entry.q.opacity, entry.q.level === null ? 'auto' : state.scene.levels[entry.q.level]].filter(Boolean).join(', ');
    li.appendChild(meta);
    li.addEventListener('click', () => showHistory(entry));
    el.history.insertBefore(li, el.history.firstChild);
    state.history = el.history.children.length;
    markCurrent();
  }
  function markCurrent() {
    for (const li of Array.from(el.history.children)) li.classList.toggle('current', !!current && li._entry === current);
  }
  function showHistory(entry) {
    current = entry;
    setForm(entry.q);
    setDisplay(entry.display);
    setGripper(entry.grasp);
    markCurrent();
    setStatus(`“${describe(entry.q)}” (from history)`);
    poseChanged();
    requestRender('full');
  }
  el.form.addEventListener('submit', (ev) => { ev.preventDefault(); ask(); });
  el.grasp.addEventListener('click', planGrasp);
  el.send.addEventListener('click', sendRobot);

  // ---------------------------------------------------------------- views
  function resetTo(i) {
    const s = state.scene;
    const c = s && s.cameras[i];
    if (!c) return;
    setFromTraining(c, s.aabb);
    layout();
    poseChanged();
    requestRender('full');
  }
  el.view.addEventListener('change', () => resetTo(Number(el.view.value)));
  el.reset.addEventListener('click', () => resetTo(Number(el.view.value)));
  window.addEventListener('resize', () => layout());

  // ---------------------------------------------------------------- start
  function option(select, value, text) {
    const o = document.createElement('option');
    o.value = value; o.textContent = text;
    select.appendChild(o);
  }
  async function start() {
    setBusy(true);
    let s;
    try {
      s = await (await api('/api/scene')).json();
    } catch (e) {
      showError('scene', e.message || String(e));
      return;
    }
    state.scene = s;
    el.runname.textContent = s.run || '';
    document.title = `clipgrasp · ${s.run || 'viewer'}`;
    if (s.sizes) {
      const max = s.sizes.max || 1024;
      fullSize = clamp(Math.round(s.sizes.full || 400), 1, max);
      previewSize = clamp(Math.round(s.sizes.preview || 100), 1, max);
    }
    setUp(Array.isArray(s.up) ? s.up : [0, 0, 1]);
    cam.sceneSize = Math.max(norm(sub(s.aabb.max, s.aabb.min)), 1e-6);
    for (const m of s.opacity_modes || []) option(el.opacity, m, m);
    (s.levels || []).forEach((name, i) => option(el.level, String(i), name));
    (s.cameras || []).forEach((c, i) => option(el.view, String(i), c.name || `camera ${i}`));
    setBusy(false);
    if (!s.grasp) el.grasp.title = s.grasp_unavailable ? `grasps are off: ${s.grasp_unavailable}` : 'grasps are off for this run';
    if (!s.robot) el.send.title = 'the robot link is off (serve --ros)';
    if (!s.features) setStatus('this run has no feature field: queries are off');
    else setStatus('ready: type a query');
    if (!s.cameras || !s.cameras.length) {
      // no training camera: look at the box from a default direction
      cam.target = scale(add(s.aabb.min, s.aabb.max), 0.5);
      cam.radius = 1.5 * cam.sceneSize; cam.az = 0.8; cam.el = 0.6; cam.fovX = 50; cam.aspect = 1;
      layout(); poseChanged(); requestRender('full');
      return;
    }
    resetTo(0);
  }
  window.addEventListener('unhandledrejection', (ev) => {
    ev.preventDefault();
    showError('error', ev.reason && ev.reason.message ? ev.reason.message : String(ev.reason));
  });
  start();
})();
