// The primo viewer page: draws the scene and the frames that primo serves (docs/viewer.md).
// Live sessions stream frames over the WebSocket /ws; finished runs (`primo view`) are fetched whole
// from /frames.json and played on a timeline. Only the newest frame is ever drawn: a page slower than
// the session skips frames (the server also skips them for a slow connection).

const $ = (id) => document.getElementById(id);

/** State exposed for the browser test (web/tests/viewer.spec.mjs) and for debugging. */
const state = {
  ready: false,
  scene: null,
  framesReceived: 0,
  framesSkipped: 0,
  framesRendered: 0,
  lastFrame: null,
  /** The frame on screen (lastFrame may be newer and not drawn yet). */
  drawnFrame: null,
  error: null,
};
window.primoViewer = state;

function showMessage(text) {
  const box = $('overlay-message');
  box.textContent = text;
  box.hidden = false;
  state.error = text;
}

let THREE;
let OrbitControls;
try {
  THREE = await import('three');
  ({ OrbitControls } = await import('three/addons/controls/OrbitControls.js'));
} catch (e) {
  // primo answers a missing three.js with where it looked and how to install it: show that.
  let served = '';
  try {
    const res = await fetch('/vendor/three/build/three.module.js');
    if (!res.ok) served = await res.text();
  } catch (_) { /* the server is gone: the generic message below */ }
  showMessage(served || ('three.js could not be loaded (' + e + ').\n' +
    'Install the page\'s libraries from the repository root with:  npm ci --prefix web'));
  throw e;
}

// A warm clay colour, lit: the browser test finds the body on screen by this hue (its saturation
// sets it apart from the orange and vermillion of the priority levels).
const BODY_COLOR = 0xd2b48c;
const SENSOR_COLOR = 0x37d0ff;
const SENSOR_MISSING_COLOR = 0x6a6f76;

// ---------------------------------------------------------------- three.js scene
const canvas = $('canvas');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
const world = new THREE.Scene();
world.background = new THREE.Color(0x1d2025);
const camera = new THREE.PerspectiveCamera(45, 1, 0.02, 200);
world.add(new THREE.HemisphereLight(0xffffff, 0x404048, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
world.add(sun);

/** Where a world point is drawn, in CSS pixels of the page (for the browser test). */
state.project = (p) => {
  const v = new THREE.Vector3(p[0], p[1], p[2]).project(camera);
  const r = canvas.getBoundingClientRect();
  return [r.left + (v.x + 1) / 2 * r.width, r.top + (1 - v.y) / 2 * r.height];
};
state.bodyColor = BODY_COLOR;

let controls = null;
let dirty = true;
const requestRender = () => { dirty = true; };

const unitCylinder = new THREE.CylinderGeometry(1, 1, 1, 10, 1);
unitCylinder.translate(0, 0.5, 0); // from y = 0 to y = 1, scaled and turned onto a segment
const unitSphere = new THREE.SphereGeometry(1, 16, 10);
// The body's capsules: a cylinder and two spheres each, finer than the markers' shapes. A scaled
// three.js CapsuleGeometry would stretch its caps; separate spheres stay round at any length.
const bodyCylinder = new THREE.CylinderGeometry(1, 1, 1, 24, 1, true);
bodyCylinder.translate(0, 0.5, 0);
const bodySphere = new THREE.SphereGeometry(1, 24, 16);
const yAxis = new THREE.Vector3(0, 1, 0);
const tmpA = new THREE.Vector3();
const tmpB = new THREE.Vector3();

/** Draws `mesh` over the body: the sensors and constraint errors must stay visible on a volume. */
function onTop(mesh) {
  mesh.renderOrder = 2;
  mesh.material.depthTest = false;
  return mesh;
}

/** Lays a unit-cylinder mesh from a to b with a radius. */
function placeSegment(mesh, a, b, radius) {
  tmpB.subVectors(b, a);
  const len = tmpB.length();
  if (!(len > 1e-6)) { mesh.visible = false; return; }
  mesh.visible = true;
  mesh.position.copy(a);
  mesh.quaternion.setFromUnitVectors(yAxis, tmpB.divideScalar(len));
  mesh.scale.set(radius, len, radius);
}

/** Lays a body capsule from joint a to joint b. At an end of the body (a head's top, a fingertip)
 *  the far cap ends at the joint instead of bulging past it; the other caps are centred on the
 *  joints, so that the capsules of neighbouring bones overlap there like a limb's joint. */
function placeCapsule(seg, a, b) {
  let end = b;
  if (seg.end) {
    tmpA.subVectors(b, a);
    const len = tmpA.length();
    end = len > seg.radius ? b.clone().addScaledVector(tmpA, -seg.radius / len) : a;
  }
  seg.capA.position.copy(a);
  seg.capB.position.copy(end);
  placeSegment(seg.cylinder, a, end, seg.radius);
}

const vec = (arr, i) => new THREE.Vector3(arr[3 * i], arr[3 * i + 1], arr[3 * i + 2]);
const vec3 = (p) => new THREE.Vector3(p[0], p[1], p[2]);

function levelColor(level) {
  const colors = state.scene?.level_colors ?? [];
  if (colors.length === 0) return '#cccccc';
  const c = colors[(Math.max(1, level) - 1) % colors.length];
  return c.color;
}

/** Everything drawn, rebuilt when a scene message arrives. */
let body = null;

/** What the drawn objects depend on: a scene message that changes it rebuilds them. */
const structureKey = (scene) => JSON.stringify([scene.joints.map((j) => [j.name, j.parent]), scene.sensors,
  (scene.props ?? []).length, (scene.meshes ?? []).length]);

function buildScene(scene) {
  const framed = body?.framed ?? false;
  if (body) world.remove(body.group);
  const group = new THREE.Group();
  const up = vec3(scene.up);
  // Floor grid in the plane normal to the up axis (GridHelper lies in XZ, normal +Y).
  const grid = new THREE.GridHelper(10, 20, 0x5a606a, 0x353a42);
  grid.quaternion.setFromUnitVectors(yAxis, up);
  group.add(grid);

  // The body: one capsule per bone, from the parent joint to the joint, with the radius the scene
  // gives (sized from the skeleton, src/viewer/body.rs). A segment with an OBJ mesh (--mesh) is drawn
  // by its mesh instead: the bones that leave the mesh's joint belong to that segment.
  const bodyMat = new THREE.MeshStandardMaterial({ color: BODY_COLOR, roughness: 0.75, metalness: 0 });
  const meshJoints = new Set((scene.meshes ?? []).map((m) => m.joint));
  const segments = scene.joints.map((j) => {
    const r = j.radius_m ?? 0;
    if (j.parent === null || j.parent === undefined || !(r > 0) || meshJoints.has(j.parent)) return null;
    const seg = { radius: r, end: !!j.end,
      cylinder: new THREE.Mesh(bodyCylinder, bodyMat), capA: new THREE.Mesh(bodySphere, bodyMat),
      capB: new THREE.Mesh(bodySphere, bodyMat) };
    seg.capA.scale.setScalar(r);
    seg.capB.scale.setScalar(r);
    group.add(seg.cylinder, seg.capA, seg.capB);
    return seg;
  });
  const sensorMat = new THREE.MeshLambertMaterial({ color: SENSOR_COLOR, emissive: 0x0a3040, depthTest: false });
  const missingMat = new THREE.MeshLambertMaterial({ color: SENSOR_MISSING_COLOR, transparent: true, opacity: 0.6,
    depthTest: false });
  const sensors = scene.sensors.map(() => {
    const m = new THREE.Mesh(new THREE.OctahedronGeometry(0.022), sensorMat);
    m.renderOrder = 2;
    m.visible = false;
    group.add(m);
    return m;
  });
  // Centre of mass: a ring on the floor and a thin line down from the centre of mass.
  const comFloor = new THREE.Mesh(new THREE.RingGeometry(0.02, 0.035, 24),
    new THREE.MeshBasicMaterial({ color: 0xff5c8a, side: THREE.DoubleSide }));
  comFloor.quaternion.setFromUnitVectors(new THREE.Vector3(0, 0, 1), up);
  comFloor.visible = false;
  group.add(comFloor);
  const comDrop = onTop(new THREE.Mesh(unitCylinder,
    new THREE.MeshBasicMaterial({ color: 0xff5c8a, transparent: true, opacity: 0.5 })));
  comDrop.visible = false;
  group.add(comDrop);
  const supportLine = new THREE.LineLoop(new THREE.BufferGeometry(),
    new THREE.LineBasicMaterial({ color: 0x7fd17f }));
  const supportFill = new THREE.Mesh(new THREE.BufferGeometry(),
    new THREE.MeshBasicMaterial({ color: 0x7fd17f, transparent: true, opacity: 0.3, side: THREE.DoubleSide, depthWrite: false }));
  // Lifted a millimetre above the floor so that it does not flicker against the grid.
  supportLine.position.copy(up).multiplyScalar(0.001);
  supportFill.position.copy(supportLine.position);
  // Their geometry is replaced every frame, so a bounding sphere computed once would be stale.
  supportLine.frustumCulled = false;
  supportFill.frustumCulled = false;
  group.add(supportLine, supportFill);
  // Props: meshes normalised along +Y from 0 to 1, scaled by the distance between their sensors.
  const props = (scene.props ?? []).map((p) => {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(p.mesh.vertices, 3));
    g.setIndex(p.mesh.indices);
    g.computeVertexNormals();
    const m = new THREE.Mesh(g, new THREE.MeshLambertMaterial({ color: p.color, side: THREE.DoubleSide }));
    m.visible = false;
    group.add(m);
    return { def: p, mesh: m, a: scene.sensors.indexOf(p.sensor_a), b: scene.sensors.indexOf(p.sensor_b) };
  });
  const meshes = (scene.meshes ?? []).map((s) => {
    const g = new THREE.BufferGeometry();
    g.setAttribute('position', new THREE.Float32BufferAttribute(s.mesh.vertices, 3));
    g.setIndex(s.mesh.indices);
    g.computeVertexNormals();
    const m = new THREE.Mesh(g, new THREE.MeshLambertMaterial({ color: 0x8fa3b8, transparent: true, opacity: 0.85 }));
    group.add(m);
    return { def: s, mesh: m };
  });
  world.add(group);
  body = { group, segments, sensors, sensorMat, missingMat, comFloor, comDrop, supportLine, supportFill, props, meshes,
    constraints: new Map(), lastSensor: [], framed, up, key: structureKey(scene) };
  if (!controls) {
    camera.up.copy(up);
    controls = new OrbitControls(camera, canvas);
    controls.addEventListener('change', requestRender);
  }
  $('title').textContent = scene.title || 'primo';
  $('legend').textContent = 'body sized from the skeleton · ◆ sensors (grey: missing) · ' +
    'lines: constraint error by level · ' +
    'ring: centre of mass on the floor · green: support polygon';
  requestRender();
}

/** One line (effector to goal) and a goal marker per constraint, coloured by level. */
function constraintGlyph(c) {
  let g = body.constraints.get(c.id);
  if (!g || g.level !== c.level) {
    if (g) { body.group.remove(g.line); body.group.remove(g.goal); }
    const mat = new THREE.MeshBasicMaterial({ color: levelColor(c.level) });
    g = { level: c.level, line: onTop(new THREE.Mesh(unitCylinder, mat)), goal: onTop(new THREE.Mesh(unitSphere, mat)) };
    g.goal.scale.setScalar(0.012);
    body.group.add(g.line, g.goal);
    body.constraints.set(c.id, g);
  }
  return g;
}

function frameCamera(frame) {
  const n = frame.joints_m.length / 3;
  if (n === 0) return;
  const box = new THREE.Box3();
  for (let i = 0; i < n; i++) box.expandByPoint(vec(frame.joints_m, i));
  const centre = box.getCenter(new THREE.Vector3());
  const up = body.up;
  // A horizontal pair of axes: for +Z up the performer faces +Y, so look from the front right.
  const a = Math.abs(up.z) > 0.5 ? new THREE.Vector3(1, 0, 0) : Math.abs(up.y) > 0.5 ? new THREE.Vector3(0, 0, 1) : new THREE.Vector3(0, 1, 0);
  const b = new THREE.Vector3().crossVectors(up, a);
  camera.position.copy(centre).addScaledVector(a, 1.3).addScaledVector(b, 2.6).addScaledVector(up, 0.45);
  controls.target.copy(centre);
  sun.position.copy(centre).addScaledVector(a, 2).addScaledVector(b, 3).addScaledVector(up, 4);
  controls.update();
  body.framed = true;
}

function drawFrame(frame) {
  if (!body) return;
  state.drawnFrame = frame;
  const s = state.scene;
  const nj = Math.min(s.joints.length, frame.joints_m.length / 3);
  for (let i = 0; i < nj; i++) {
    const seg = body.segments[i];
    const parent = s.joints[i].parent;
    if (seg && parent !== null && parent < nj) placeCapsule(seg, vec(frame.joints_m, parent), vec(frame.joints_m, i));
  }
  for (let i = 0; i < body.sensors.length; i++) {
    const m = body.sensors[i];
    const valid = frame.sensor_valid?.[i] === 1;
    if (valid) body.lastSensor[i] = vec(frame.sensors_m, i);
    const p = body.lastSensor[i];
    m.visible = !!p; // a missing sensor stays, greyed, where it was last seen
    if (p) m.position.copy(p);
    m.material = valid ? body.sensorMat : body.missingMat;
  }
  const seen = new Set();
  for (const c of frame.constraints) {
    seen.add(c.id);
    const g = constraintGlyph(c);
    const has = c.goal_m && c.effector_m;
    g.goal.visible = !!c.goal_m && c.active;
    if (c.goal_m) g.goal.position.copy(vec3(c.goal_m));
    if (has && c.active) placeSegment(g.line, vec3(c.effector_m), vec3(c.goal_m), 0.004);
    else g.line.visible = false;
  }
  for (const [id, g] of body.constraints) {
    if (!seen.has(id)) { g.line.visible = false; g.goal.visible = false; }
  }
  if (frame.com_floor_m && frame.com_m) {
    body.comFloor.visible = true;
    body.comFloor.position.copy(vec3(frame.com_floor_m));
    placeSegment(body.comDrop, vec3(frame.com_floor_m), vec3(frame.com_m), 0.002);
  }
  const poly = frame.support_m ?? [];
  const polyPoints = poly.map(vec3);
  body.supportLine.geometry.setFromPoints(polyPoints);
  body.supportLine.visible = poly.length >= 2;
  // A triangle fan of the convex polygon.
  const fan = [];
  for (let i = 1; i + 1 < polyPoints.length; i++) fan.push(polyPoints[0], polyPoints[i], polyPoints[i + 1]);
  body.supportFill.geometry.setFromPoints(fan);
  body.supportFill.visible = fan.length > 0;
  for (const p of body.props) {
    const pa = body.lastSensor[p.a];
    const pb = body.lastSensor[p.b];
    if (!pa || !pb) { p.mesh.visible = false; continue; }
    tmpA.subVectors(pb, pa);
    const len = tmpA.length();
    p.mesh.visible = len > 1e-6;
    p.mesh.position.copy(pa);
    p.mesh.quaternion.setFromUnitVectors(yAxis, tmpA.divideScalar(len || 1));
    p.mesh.scale.setScalar(len);
  }
  for (const m of body.meshes) {
    const j = m.def.joint;
    if (frame.joint_quats?.length >= 4 * (j + 1)) {
      m.mesh.position.copy(vec(frame.joints_m, j));
      m.mesh.quaternion.set(frame.joint_quats[4 * j], frame.joint_quats[4 * j + 1], frame.joint_quats[4 * j + 2], frame.joint_quats[4 * j + 3]);
    }
  }
  if (!body.framed) frameCamera(frame);
  requestRender();
}

// ---------------------------------------------------------------- panel
const fmt = (v, digits = 4) => (v === null || v === undefined || !Number.isFinite(v)) ? 'n/a'
  : (Math.abs(v) >= 1e-3 || v === 0 ? v.toPrecision(digits) : v.toExponential(2));

let constraintKey = '';
let lastPanel = 0;

function updatePanel(frame, force) {
  $('frame-counter').textContent = String(frame.index);
  $('frames-received').textContent = String(state.framesReceived);
  $('frames-skipped').textContent = String(state.framesSkipped);
  $('frame-time').textContent = frame.time_s.toFixed(2) + ' s';
  $('generation').textContent = String(frame.generation);
  const now = performance.now();
  if (!force && now - lastPanel < 100) return; // the rest at most ten times a second
  lastPanel = now;
  $('iterations').textContent = String(frame.iterations);
  $('solve-us').textContent = Number.isFinite(frame.solve_us) ? Math.round(frame.solve_us) + ' µs' : 'n/a';
  $('solve-status').textContent = frame.status || '–';
  const box = $('recipe-error-box');
  if (frame.recipe_error) {
    const stale = frame.recipe_error_generation !== null && frame.recipe_error_generation < frame.generation;
    $('recipe-error').textContent = frame.recipe_error +
      (stale ? `\n(before the reload to generation ${frame.generation})` : '') +
      (frame.recipe_errors > 1 ? `\n${frame.recipe_errors} errors so far` : '');
    box.className = stale ? 'stale' : 'error';
  } else {
    $('recipe-error').textContent = 'none';
    box.className = 'ok';
  }
  const sorted = [...frame.constraints].sort((a, b) => a.level - b.level || a.id - b.id);
  const key = sorted.map((c) => `${c.id}:${c.level}:${c.name}`).join('|');
  const root = $('constraints');
  if (key !== constraintKey) {
    constraintKey = key;
    root.textContent = '';
    let level = null;
    for (const c of sorted) {
      if (c.level !== level) {
        level = c.level;
        const h = document.createElement('div');
        h.className = 'level';
        h.dataset.level = String(level);
        h.innerHTML = `<span class="swatch" style="background:${levelColor(level)}"></span>level ${level}`;
        root.appendChild(h);
      }
      const row = document.createElement('div');
      row.className = 'constraint';
      row.dataset.id = String(c.id);
      row.dataset.level = String(c.level);
      row.innerHTML = '<span class="name"></span><span class="residual"></span>';
      row.querySelector('.name').textContent = `${c.name} (${c.kind})`;
      root.appendChild(row);
    }
  }
  for (const c of sorted) {
    const row = root.querySelector(`.constraint[data-id="${c.id}"]`);
    if (!row) continue;
    const unit = ['orientation', 'look_at', 'joint_target', 'posture'].includes(c.kind) ? ' rad' : ' m';
    row.querySelector('.residual').textContent = c.active ? fmt(c.residual, 3) + unit : 'inactive';
    row.className = 'constraint' + (c.active ? (c.within ? '' : ' out') : ' inactive');
  }
}

// ---------------------------------------------------------------- video
const video = $('video');
let videoOffset = 0;

function setupVideo(scene) {
  if (!scene.video) return;
  $('video-box').hidden = false;
  videoOffset = scene.video.offset_s || 0;
  video.src = scene.video.url;
  $('video-info').textContent = `${scene.video.name}, offset ${videoOffset} s`;
}

/** Drift allowed while playing before the page seeks the video (seeking stutters, so not each frame). */
const VIDEO_PLAYING_SLACK_S = 0.25;
/** Drift allowed while paused: a paused picture must be the frame's (less than a frame of 60 fps video). */
const VIDEO_PAUSED_SLACK_S = 0.01;

/** Keeps the video at frame time + offset: within a quarter second while playing (a hard seek only
 *  when it drifted further, and never while a seek is still running), exactly while paused. */
function syncVideo(timeS, playing, rate) {
  if (!state.scene?.video || !(video.readyState >= 1)) return;
  const want = timeS + videoOffset;
  // Paused first, so that a seek below lands on a paused video.
  if (!playing && !video.paused) video.pause();
  if (want < 0 || (Number.isFinite(video.duration) && want > video.duration)) { video.pause(); return; }
  // A video without a duration field (a MediaRecorder WebM reports Infinity) is only known to be over
  // once it ended: play() would restart it from 0, so it waits at its end.
  if (video.ended && want >= video.currentTime) return;
  const slack = playing ? VIDEO_PLAYING_SLACK_S : VIDEO_PAUSED_SLACK_S;
  if (!video.seeking && Math.abs(video.currentTime - want) > slack) video.currentTime = want;
  if (video.playbackRate !== rate) video.playbackRate = rate;
  if (playing && video.paused) video.play().catch(() => {});
}

/** The video's first sync: its metadata usually arrives after the first frame was shown. */
function resyncVideo() {
  const f = timeline.frames[timeline.index];
  if (f) syncVideo(f.time_s, timeline.playing, timeline.speed);
  else if (state.lastFrame && state.scene?.mode === 'live') syncVideo(state.lastFrame.time_s, true, 1);
}
video.addEventListener('loadedmetadata', resyncVideo);
// A scrub while a seek was still running was skipped (see syncVideo): catch up when it lands.
video.addEventListener('seeked', () => { if (!timeline.playing) resyncVideo(); });

// ---------------------------------------------------------------- live stream
function connectLive() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onopen = () => { $('connection').textContent = 'live: connected'; };
  ws.onclose = () => {
    $('connection').textContent = 'live: disconnected (retrying)';
    setTimeout(connectLive, 1000);
  };
  ws.onmessage = (ev) => {
    let msg;
    try { msg = JSON.parse(ev.data); } catch (e) { return; }
    if (msg.type === 'scene') {
      const first = !state.scene;
      state.scene = msg;
      if (first || structureKey(msg) !== body?.key) buildScene(msg);
      if (first) setupVideo(msg);
    } else if (msg.type === 'frame') {
      state.framesReceived += 1;
      state.framesSkipped += msg.skipped || 0;
      state.lastFrame = msg; // drawn at the next animation frame; older undrawn frames are dropped
      pending = true;
    }
  };
}

let pending = false;

// ---------------------------------------------------------------- recorded timeline
const timeline = { frames: [], index: 0, playing: false, speed: 1, startWall: 0, startTime: 0 };

async function loadRecorded() {
  $('connection').textContent = 'finished run: loading frames…';
  const res = await fetch('/frames.json');
  const data = await res.json();
  timeline.frames = data.frames;
  state.framesReceived = data.frames.length;
  $('connection').textContent = `finished run: ${data.frames.length} frames`;
  $('timeline').hidden = false;
  const scrub = $('scrub');
  scrub.max = String(Math.max(0, data.frames.length - 1));
  scrub.addEventListener('input', () => { seek(Number(scrub.value)); });
  $('play').addEventListener('click', () => setPlaying(!timeline.playing));
  $('speed').addEventListener('change', () => {
    timeline.speed = Number($('speed').value) || 1;
    if (timeline.playing) setPlaying(true);
  });
  window.addEventListener('keydown', (e) => { if (e.code === 'Space' && e.target === document.body) { e.preventDefault(); setPlaying(!timeline.playing); } });
  seek(0);
}

function seek(i) {
  const n = timeline.frames.length;
  if (n === 0) return;
  timeline.index = Math.max(0, Math.min(n - 1, i));
  const f = timeline.frames[timeline.index];
  timeline.startWall = performance.now();
  timeline.startTime = f.time_s;
  $('scrub').value = String(timeline.index);
  $('timeline-time').textContent = f.time_s.toFixed(2) + ' s';
  state.lastFrame = f;
  pending = true;
  syncVideo(f.time_s, timeline.playing, timeline.speed);
}

function setPlaying(on) {
  if (on && timeline.index >= timeline.frames.length - 1) seek(0);
  timeline.playing = on;
  $('play').textContent = on ? 'Pause' : 'Play';
  seek(timeline.index);
}

/** The frame whose time is the playback time (frames are in time order). */
function advanceTimeline() {
  if (!timeline.playing) return;
  const t = timeline.startTime + (performance.now() - timeline.startWall) / 1000 * timeline.speed;
  const frames = timeline.frames;
  let i = timeline.index;
  while (i + 1 < frames.length && frames[i + 1].time_s <= t) i++;
  if (i !== timeline.index) {
    timeline.index = i;
    $('scrub').value = String(i);
    $('timeline-time').textContent = frames[i].time_s.toFixed(2) + ' s';
    state.lastFrame = frames[i];
    pending = true;
  }
  if (i >= frames.length - 1) { timeline.playing = false; $('play').textContent = 'Play'; }
  syncVideo(frames[i].time_s, timeline.playing, timeline.speed);
}

// ---------------------------------------------------------------- main loop
function resize() {
  const r = canvas.parentElement.getBoundingClientRect();
  const w = Math.max(1, Math.floor(r.width));
  const h = Math.max(1, Math.floor(r.height));
  if (canvas.width !== Math.floor(w * renderer.getPixelRatio()) || canvas.height !== Math.floor(h * renderer.getPixelRatio())) {
    renderer.setSize(w, h, false);
    camera.aspect = w / h;
    camera.updateProjectionMatrix();
    requestRender();
  }
}

function loop() {
  requestAnimationFrame(loop);
  resize();
  advanceTimeline();
  if (pending && state.lastFrame && body) {
    pending = false;
    drawFrame(state.lastFrame);
    updatePanel(state.lastFrame, state.scene?.mode !== 'live');
    if (state.scene?.mode === 'live') syncVideo(state.lastFrame.time_s, true, 1);
  }
  if (dirty && body) {
    dirty = false;
    renderer.render(world, camera);
    state.framesRendered += 1;
  }
}

async function main() {
  const res = await fetch('/scene.json');
  const scene = await res.json();
  state.scene = scene;
  buildScene(scene);
  setupVideo(scene);
  state.ready = true;
  requestAnimationFrame(loop);
  if (scene.mode === 'recorded') await loadRecorded();
  else connectLive();
}

main().catch((e) => showMessage('viewer: ' + e));
