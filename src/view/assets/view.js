// The swarm view: draws the frames of /ws (layout in src/view/snapshot.rs) with three.js.
// ENU metres, z up. Left drag orbits, right (or shift) drag pans, the wheel zooms.
import * as THREE from '/vendor/three.module.min.js';

// Mode codes of the frame's state bytes (bit 7: armed), and their colours.
const MODES = [
  ['idle', '#7b8494'], ['streaming', '#ebcb8b'], ['controlled', '#a3be8c'],
  ['landing', '#d08770'], ['lost', '#bf616a'], ['recorded', '#88c0d0'],
];
const BACKGROUND = 0x10141a;
const TRAIL_MAX_N = 200;   // trails are kept for swarms up to this size
const TRAIL_LEN = 150;     // frames a trail keeps
const SPHERE_MAX_N = 2000; // d_safe spheres are drawn for swarms up to this size
const MESH_MAX_N = 2000;   // above, vehicles are points (one vertex each), not spheres
const probe = new URLSearchParams(location.search).has('probe');

const $ = (id) => document.getElementById(id);
const host = $('scene');
const renderer = new THREE.WebGLRenderer({ antialias: true });
renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
host.appendChild(renderer.domElement);
const scene = new THREE.Scene();
scene.background = new THREE.Color(BACKGROUND);
const camera = new THREE.PerspectiveCamera(50, 1, 0.05, 1e6);
camera.up.set(0, 0, 1);
const orbit = { target: new THREE.Vector3(), dist: 50, az: -Math.PI / 3, el: 0.6 };

let meta = null, n = 0, frames = 0, fitted = false, lastFrame = null;
let vehicles = null, spheres = null, leaders = null, trails = null, pairLines = null;
let closestLine = null, grid = null;
let trailBuf = null, trailCount = 0, trailHead = 0;
let prevStates = null, radius = 0.3, page = 0, pages = 1, playing = true, dragging = false;
let ws = null;

function resize() {
  const w = host.clientWidth || 800, h = host.clientHeight || 600;
  renderer.setSize(w, h);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
  render();
}

function placeCamera() {
  const c = Math.cos(orbit.el);
  camera.position.set(
    orbit.target.x + orbit.dist * c * Math.cos(orbit.az),
    orbit.target.y + orbit.dist * c * Math.sin(orbit.az),
    orbit.target.z + orbit.dist * Math.sin(orbit.el));
  camera.lookAt(orbit.target);
}

function render() {
  placeCamera();
  renderer.render(scene, camera);
  // The probe is costly with software WebGL: the first frames, then one in 20.
  if (probe && (frames < 3 || frames % 20 === 0)) countDrawn();
}

// Pixels of the canvas that are not the background, one in 4 × 4 (the test reads the count
// from the DOM).
function countDrawn() {
  const gl = renderer.getContext();
  const w = gl.drawingBufferWidth, h = gl.drawingBufferHeight;
  const px = new Uint8Array(4 * w * h);
  gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, px);
  const [r0, g0, b0] = [(BACKGROUND >> 16) & 255, (BACKGROUND >> 8) & 255, BACKGROUND & 255];
  let lit = 0;
  for (let y = 0; y < h; y += 4) {
    for (let x = 0; x < w; x += 4) {
      const k = 4 * (y * w + x);
      if (Math.abs(px[k] - r0) + Math.abs(px[k + 1] - g0) + Math.abs(px[k + 2] - b0) > 40) lit++;
    }
  }
  $('stats').dataset.drawn = String(lit);
}

function lineSegments(color, count) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(6 * count), 3));
  g.setDrawRange(0, 0);
  const l = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color }));
  l.frustumCulled = false;
  scene.add(l);
  return l;
}

// Vehicles as spheres: one instance each, scaled to `radius` once the swarm is framed.
function meshMarkers(count) {
  const mesh = new THREE.InstancedMesh(new THREE.IcosahedronGeometry(1, 1),
    new THREE.MeshBasicMaterial(), count);
  mesh.frustumCulled = false;
  const a = mesh.instanceMatrix.array;
  return {
    obj: mesh,
    scale(r) {
      for (let i = 0; i < count; i++) { a[16 * i] = a[16 * i + 5] = a[16 * i + 10] = r; }
    },
    setPositions(pos) {
      for (let i = 0; i < count; i++) {
        a[16 * i + 12] = pos[3 * i]; a[16 * i + 13] = pos[3 * i + 1]; a[16 * i + 14] = pos[3 * i + 2];
      }
      mesh.instanceMatrix.needsUpdate = true;
    },
    setColor(i, c) { mesh.setColorAt(i, c); },
    commit() { mesh.instanceColor.needsUpdate = true; },
  };
}

// Vehicles of a large swarm as points: one vertex each, a few pixels wide.
function pointMarkers(count) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(new Float32Array(3 * count), 3));
  g.setAttribute('color', new THREE.BufferAttribute(new Float32Array(3 * count), 3));
  const pts = new THREE.Points(g, new THREE.PointsMaterial({ size: 3, sizeAttenuation: false,
    vertexColors: true }));
  pts.frustumCulled = false;
  return {
    obj: pts,
    scale() {},
    setPositions(pos) {
      g.getAttribute('position').array.set(pos);
      g.getAttribute('position').needsUpdate = true;
    },
    setColor(i, c) { g.getAttribute('color').setXYZ(i, c.r, c.g, c.b); },
    commit() { g.getAttribute('color').needsUpdate = true; },
  };
}

// Build the scene's objects for `meta`'s vehicles.
function build() {
  n = meta.names.length;
  vehicles = n > MESH_MAX_N ? pointMarkers(n) : meshMarkers(n);
  for (let i = 0; i < n; i++) vehicles.setColor(i, new THREE.Color(MODES[0][1]));
  vehicles.commit();
  scene.add(vehicles.obj);
  if (meta.d_safe_m && n <= SPHERE_MAX_N) {
    spheres = new THREE.InstancedMesh(new THREE.IcosahedronGeometry(meta.d_safe_m / 2, 2),
      new THREE.MeshBasicMaterial({ color: 0x5e81ac, transparent: true, opacity: 0.15,
        depthWrite: false }), n);
    spheres.frustumCulled = false;
    spheres.visible = $('o-spheres').checked;
    scene.add(spheres);
  } else {
    $('o-spheres').disabled = true;
  }
  const lg = new THREE.BufferGeometry();
  lg.setAttribute('position', new THREE.BufferAttribute(new Float32Array(3 * n), 3));
  leaders = new THREE.Points(lg, new THREE.PointsMaterial({ color: 0xeceff4, size: 4,
    sizeAttenuation: false }));
  leaders.frustumCulled = false;
  scene.add(leaders);
  if (n <= TRAIL_MAX_N) {
    trails = lineSegments(0x4c566a, n * (TRAIL_LEN - 1));
    trailBuf = new Float32Array(3 * n * TRAIL_LEN);
  }
  pairLines = lineSegments(0xebcb8b, 64);
  closestLine = lineSegments(0xbf616a, 1);
  if (meta.geofence) {
    const [lo, hi] = meta.geofence;
    const box = new THREE.Box3(new THREE.Vector3(...lo), new THREE.Vector3(...hi));
    scene.add(new THREE.Box3Helper(box, 0xb48ead));
  }
  $('heading').textContent = `swarm view: ${meta.scenario || ''}`;
  $('f-n').textContent = String(n);
  $('stats').dataset.vehicles = String(n);
  $('legend').innerHTML = MODES.map(([m, c]) =>
    `<span><i class="dot" style="background:${c}"></i>${m}</span>`).join('');
  if (meta.replay) {
    const s = $('slider');
    s.min = meta.replay.t0; s.max = meta.replay.t1;
    s.step = Math.max((meta.replay.t1 - meta.replay.t0) / 1000, 0.001);
    $('replay').style.display = 'block';
  }
  resize();
}

// Frame the swarm (and the geofence) on the first frame.
function fit(pos) {
  const box = new THREE.Box3();
  const v = new THREE.Vector3();
  for (let i = 0; i < n; i++) {
    v.set(pos[3 * i], pos[3 * i + 1], pos[3 * i + 2]);
    if (Number.isFinite(v.x + v.y + v.z)) box.expandByPoint(v);
  }
  if (box.isEmpty()) return;
  if (meta.geofence) {
    box.expandByPoint(new THREE.Vector3(...meta.geofence[0]));
    box.expandByPoint(new THREE.Vector3(...meta.geofence[1]));
  }
  const size = Math.max(box.max.x - box.min.x, box.max.y - box.min.y, box.max.z - box.min.z, 4);
  box.getCenter(orbit.target);
  orbit.dist = 1.3 * size / Math.tan(camera.fov * Math.PI / 360);
  // Markers visible at this distance, yet smaller than the spacing of a dense swarm.
  const spacing = size / Math.max(Math.cbrt(n), 1);
  radius = Math.max(Math.min(size / 60, spacing / 4, (meta.d_safe_m || 1e9) / 4), 0.05);
  vehicles.scale(radius);
  grid = new THREE.GridHelper(size * 2, 20, 0x2e3440, 0x242a33);
  grid.rotation.x = Math.PI / 2;
  grid.position.set(orbit.target.x, orbit.target.y, Math.min(box.min.z, 0));
  scene.add(grid);
  fitted = true;
}

function setSegments(lines, coords, count) {
  const attr = lines.geometry.getAttribute('position');
  if (attr.array.length < coords.length) {
    lines.geometry.setAttribute('position', new THREE.BufferAttribute(
      new Float32Array(Math.max(coords.length, 2 * attr.array.length)), 3));
  }
  const a = lines.geometry.getAttribute('position');
  a.array.set(coords);
  a.needsUpdate = true;
  lines.geometry.setDrawRange(0, 2 * count);
}

function updateTrails(pos) {
  trailBuf.set(pos, 3 * n * trailHead);
  trailHead = (trailHead + 1) % TRAIL_LEN;
  trailCount = Math.min(trailCount + 1, TRAIL_LEN);
  const seg = [];
  for (let i = 0; i < n; i++) {
    for (let k = 0; k + 1 < trailCount; k++) {
      const s0 = (trailHead - trailCount + k + TRAIL_LEN) % TRAIL_LEN;
      const s1 = (s0 + 1) % TRAIL_LEN;
      for (const s of [s0, s1]) {
        const o = 3 * (n * s + i);
        seg.push(trailBuf[o], trailBuf[o + 1], trailBuf[o + 2]);
      }
    }
  }
  setSegments(trails, seg, seg.length / 6);
  trails.visible = $('o-trails').checked;
}

function onFrame(buf) {
  const dv = new DataView(buf);
  if (String.fromCharCode(...new Uint8Array(buf, 0, 4)) !== 'SWV1' || !meta) return;
  const fn = dv.getUint32(4, true);
  if (fn !== n) return;
  const t = dv.getFloat64(8, true), cd = dv.getFloat32(16, true);
  const ci = dv.getInt32(20, true), cj = dv.getInt32(24, true);
  const loopUs = dv.getFloat32(28, true), flags = dv.getUint32(32, true);
  const m = dv.getUint32(36, true);
  let off = 40;
  const pos = new Float32Array(buf, off, 3 * n); off += 12 * n;
  let tgt = null;
  if (flags & 1) { tgt = new Float32Array(buf, off, 3 * n); off += 12 * n; }
  const states = new Uint8Array(buf, off, n); off += Math.ceil(n / 4) * 4;
  const pairs = new Uint32Array(buf, off, 2 * m);
  if (!fitted) fit(pos);
  vehicles.setPositions(pos);
  colour(states);
  if (spheres) {
    const b = spheres.instanceMatrix.array;
    for (let i = 0; i < n; i++) {
      b[16 * i + 12] = pos[3 * i]; b[16 * i + 13] = pos[3 * i + 1]; b[16 * i + 14] = pos[3 * i + 2];
    }
    spheres.instanceMatrix.needsUpdate = true;
    spheres.visible = $('o-spheres').checked;
  }
  leaders.visible = !!tgt && $('o-leaders').checked;
  if (tgt) {
    leaders.geometry.getAttribute('position').array.set(tgt);
    leaders.geometry.getAttribute('position').needsUpdate = true;
  }
  if (trails) updateTrails(pos);
  const pc = [];
  for (let k = 0; k < m; k++) {
    const p = pairs[2 * k], q = pairs[2 * k + 1];
    if (p < n && q < n) pc.push(...pos.subarray(3 * p, 3 * p + 3), ...pos.subarray(3 * q, 3 * q + 3));
  }
  setSegments(pairLines, pc, pc.length / 6);
  pairLines.visible = $('o-pairs').checked;
  if (ci >= 0 && cj >= 0 && ci < n && cj < n) {
    setSegments(closestLine, [...pos.subarray(3 * ci, 3 * ci + 3), ...pos.subarray(3 * cj, 3 * cj + 3)], 1);
  } else {
    closestLine.geometry.setDrawRange(0, 0);
  }
  frames++;
  lastFrame = { t, cd, loopUs };
  $('f-t').textContent = `${t.toFixed(2)} s`;
  if (Number.isFinite(cd)) {
    const who = ci >= 0 ? ` (${meta.names[ci]}–${meta.names[cj]})` : '';
    $('f-closest').textContent = `${cd.toFixed(3)} m${who}`;
  }
  $('f-loop').textContent = Number.isFinite(loopUs) ? `${loopUs.toFixed(0)} µs law` : '–';
  if (meta.replay && !dragging) $('slider').value = t;
  render();
  const st = $('stats').dataset;
  st.frames = String(frames);
  st.t = String(t);
  document.title = `swarm view: ${n} vehicles, ${frames} frames`;
}

function colour(states) {
  if (!prevStates) prevStates = new Uint8Array(n).fill(255);
  const c = new THREE.Color();
  let changed = false;
  for (let i = 0; i < n; i++) {
    if (states[i] === prevStates[i]) continue;
    const mode = states[i] & 0x7f, armed = states[i] & 0x80;
    c.set((MODES[mode] || MODES[0])[1]);
    // A flying mode while disarmed is drawn dim.
    if (!armed && mode >= 1 && mode <= 3) c.multiplyScalar(0.55);
    vehicles.setColor(i, c);
    prevStates[i] = states[i];
    changed = true;
  }
  if (changed) vehicles.commit();
}

function fmt(x, digits) { return x == null ? '–' : x.toFixed(digits); }

function onTable(tb) {
  page = tb.page; pages = tb.pages;
  $('f-phase').textContent = tb.phase;
  $('f-pairs').textContent = String(tb.pairs);
  if (tb.closest && tb.closest.a) {
    $('f-closest').textContent = `${tb.closest.distance_m.toFixed(3)} m (${tb.closest.a}–${tb.closest.b})`;
  }
  if (tb.loop_us != null) $('f-loop').textContent = `${tb.loop_us.toFixed(0)} µs law, ${tb.missed} missed`;
  $('page').textContent = `${page + 1}/${pages}`;
  $('rows').innerHTML = tb.rows.map((r) => {
    const colour = (MODES.find(([m]) => m === r.mode) || MODES[0])[1];
    return `<tr><td>${r.name}</td><td>${r.network}</td><td>${r.sysid}</td>` +
      `<td><i class="dot" style="background:${colour}"></i>${r.mode}</td>` +
      `<td>${r.armed ? 'yes' : 'no'}</td><td>${fmt(r.link_age_s, 2)}</td>` +
      `<td>${fmt(r.tracking_error_m, 3)}</td></tr>`;
  }).join('');
  if (tb.play) {
    playing = tb.play.playing;
    $('play').textContent = playing ? 'pause' : 'play';
  }
}

function send(cmd) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(cmd)); }

function connect() {
  ws = new WebSocket(`ws://${location.host}/ws`);
  ws.binaryType = 'arraybuffer';
  ws.onopen = () => { $('status').textContent = ''; };
  ws.onclose = () => { $('status').textContent = 'disconnected (the run ended?)'; };
  ws.onmessage = (ev) => {
    if (typeof ev.data !== 'string') { onFrame(ev.data); return; }
    const msg = JSON.parse(ev.data);
    if (msg.kind === 'meta') { meta = msg; build(); }
    if (msg.kind === 'table') onTable(msg);
  };
}

// Controls.
let drag = null;
renderer.domElement.addEventListener('contextmenu', (e) => e.preventDefault());
renderer.domElement.addEventListener('pointerdown', (e) => {
  drag = { x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey };
});
window.addEventListener('pointerup', () => { drag = null; });
window.addEventListener('pointermove', (e) => {
  if (!drag) return;
  const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
  drag.x = e.clientX; drag.y = e.clientY;
  if (drag.pan) {
    const k = orbit.dist / 800;
    const right = new THREE.Vector3().setFromMatrixColumn(camera.matrix, 0);
    const up = new THREE.Vector3().setFromMatrixColumn(camera.matrix, 1);
    orbit.target.addScaledVector(right, -dx * k).addScaledVector(up, dy * k);
  } else {
    orbit.az -= dx * 0.005;
    orbit.el = Math.max(-1.5, Math.min(1.5, orbit.el + dy * 0.005));
  }
  render();
});
renderer.domElement.addEventListener('wheel', (e) => {
  e.preventDefault();
  orbit.dist *= Math.exp(e.deltaY * 0.001);
  render();
}, { passive: false });
window.addEventListener('resize', resize);
$('prev').onclick = () => send({ cmd: 'page', page: Math.max(page - 1, 0) });
$('next').onclick = () => send({ cmd: 'page', page: Math.min(page + 1, pages - 1) });
$('play').onclick = () => send({ cmd: playing ? 'pause' : 'play' });
$('speed').onchange = (e) => send({ cmd: 'speed', x: Number(e.target.value) });
$('slider').addEventListener('input', () => { dragging = true; });
$('slider').addEventListener('change', (e) => {
  dragging = false;
  send({ cmd: 'seek', t: Number(e.target.value) });
});
for (const id of ['o-trails', 'o-leaders', 'o-pairs', 'o-spheres']) {
  $(id).addEventListener('change', () => {
    if (spheres) spheres.visible = $('o-spheres').checked;
    if (trails) trails.visible = $('o-trails').checked;
    leaders.visible = $('o-leaders').checked && lastFrame !== null;
    pairLines.visible = $('o-pairs').checked;
    render();
  });
}
resize();
connect();
