// The 3D voxel viewer that `forecastocc view` writes into one self-contained HTML page
// (crates/occ-eval/src/viewer.rs builds the page and the data block this script reads).
//
// Data (the JSON in <script id="occ-data">): the grid (`dims` [X, Y, Z], `voxel` edge in metres,
// `lower` corner of voxel (0,0,0) in the ego frame), the classes with their colours, the `empty`
// class, horizon labels, and `panels`, each with one zlib-compressed, base64 grid per horizon:
// `[x][y][z]` C order, one byte per voxel = class | 0x80 where the voxel is unobserved.
// The ego frame is x forward, y left, z up; the view keeps z up.
//
// Each panel is its own scene with one InstancedMesh per class (cubes), drawn into its own
// viewport of one canvas under one shared orbit camera. Voxels whose six neighbours are all
// drawn are skipped: they cannot be seen, and skipping them keeps a 200x200x16 grid light.
//
// `#selftest` in the URL makes the page check itself (tools/test_viewer.sh runs it in headless
// Chromium): it renders +1 s and the last horizon, reads the pixels back, and writes a JSON
// verdict into <pre id="selftest">.
(() => {
  'use strict';
  const T = THREE;
  const D = JSON.parse(document.getElementById('occ-data').textContent);
  const UNOBSERVED = 0x80;
  const BACKGROUND = [0x16, 0x17, 0x1c];
  const [NX, NY, NZ] = D.dims;
  const N = NX * NY * NZ;
  const S = D.voxel;
  const selftest = location.hash === '#selftest';

  const state = { h: 0, hidden: new Set(), useMask: true };
  const el = (id) => document.getElementById(id);

  async function inflate(b64, what) {
    let out;
    try {
      const bin = atob(b64);
      const bytes = new Uint8Array(bin.length);
      for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
      const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream('deflate'));
      out = new Uint8Array(await new Response(stream).arrayBuffer());
    } catch (e) {
      throw new Error(`${what}: the grid's data is damaged (${e && e.message ? e.message : e})`);
    }
    if (out.length !== N) throw new Error(`${what}: the grid holds ${out.length} voxels, expected ${N}`);
    return out;
  }

  // World position of a voxel centre.
  const centre = (x, y, z) => [
    D.lower[0] + (x + 0.5) * S,
    D.lower[1] + (y + 0.5) * S,
    D.lower[2] + (z + 0.5) * S,
  ];

  function egoMarker() {
    const g = new T.Group();
    const e = D.ego;
    const body = new T.Mesh(
      new T.BoxGeometry(e.size[0], e.size[1], e.size[2]),
      new T.MeshLambertMaterial({ color: 0xffffff, emissive: 0x303030 }),
    );
    body.position.set(e.centre[0], e.centre[1], e.centre[2]);
    const edges = new T.LineSegments(
      new T.EdgesGeometry(body.geometry),
      new T.LineBasicMaterial({ color: 0xff3060 }),
    );
    body.add(edges);
    // an arrow on the roof pointing forward (+x)
    const arrow = new T.Mesh(
      new T.ConeGeometry(e.size[1] * 0.35, e.size[0] * 0.45, 16),
      new T.MeshLambertMaterial({ color: 0xff3060, emissive: 0x401018 }),
    );
    arrow.rotation.z = -Math.PI / 2; // the cone's tip (+y) turned to +x
    arrow.position.set(e.centre[0] + e.size[0] * 0.1, e.centre[1], e.centre[2] + e.size[2] * 0.5 + 0.3);
    g.add(body, arrow);
    return g;
  }

  function makeScene() {
    const scene = new T.Scene();
    scene.background = new T.Color(`rgb(${BACKGROUND.join(',')})`);
    scene.add(new T.AmbientLight(0xffffff, 1.1));
    const sun = new T.DirectionalLight(0xffffff, 1.9);
    sun.position.set(-0.35, -0.55, 1.0);
    const fill = new T.DirectionalLight(0xffffff, 0.6);
    fill.position.set(0.6, 0.4, 0.3);
    scene.add(sun, fill, egoMarker());
    return scene;
  }

  const cube = new T.BoxGeometry(S * 0.94, S * 0.94, S * 0.94);
  const classById = new Map(D.classes.map((c) => [c.id, c]));
  const materials = new Map(
    D.classes.map((c) => [c.id, new T.MeshLambertMaterial({ color: new T.Color(`rgb(${c.rgb.join(',')})`) })]),
  );

  // Voxels drawn for the current toggles: 1 where shown.
  function shownMask(grid, out) {
    for (let i = 0; i < N; i++) {
      const v = grid[i];
      const c = v & 0x7f;
      out[i] = c === D.empty || state.hidden.has(c) || (state.useMask && v & UNOBSERVED) ? 0 : 1;
    }
  }

  const scratch = new Uint8Array(N);
  function fill(panel) {
    const grid = panel.grids[state.h];
    shownMask(grid, scratch);
    for (const m of panel.meshes.values()) m.count = 0;
    const sx = NY * NZ;
    let drawn = 0;
    let shown = 0;
    for (let x = 0; x < NX; x++) {
      for (let y = 0; y < NY; y++) {
        const base = (x * NY + y) * NZ;
        for (let z = 0; z < NZ; z++) {
          const i = base + z;
          if (!scratch[i]) continue;
          shown++;
          const interior = x > 0 && x < NX - 1 && y > 0 && y < NY - 1 && z > 0 && z < NZ - 1
            && scratch[i - 1] && scratch[i + 1] && scratch[i - NZ] && scratch[i + NZ]
            && scratch[i - sx] && scratch[i + sx];
          if (interior) continue;
          const mesh = panel.meshes.get(grid[i] & 0x7f);
          const a = mesh.instanceMatrix.array;
          const o = mesh.count * 16 + 12;
          const p = centre(x, y, z);
          a[o] = p[0];
          a[o + 1] = p[1];
          a[o + 2] = p[2];
          mesh.count++;
          drawn++;
        }
      }
    }
    for (const m of panel.meshes.values()) m.instanceMatrix.needsUpdate = true;
    panel.shown = shown;
    panel.drawn = drawn;
  }

  function buildPanel(p, grids) {
    const scene = makeScene();
    // capacity per class: its largest voxel count over the horizons
    const capacity = new Map();
    for (const g of grids) {
      const counts = new Map();
      for (let i = 0; i < N; i++) {
        const c = g[i] & 0x7f;
        if (c !== D.empty) counts.set(c, (counts.get(c) || 0) + 1);
      }
      for (const [c, n] of counts) capacity.set(c, Math.max(capacity.get(c) || 0, n));
    }
    const meshes = new Map();
    for (const [c, n] of capacity) {
      if (!materials.has(c)) throw new Error(`panel ${p.name}: class ${c} is not in the class table`);
      const mesh = new T.InstancedMesh(cube, materials.get(c), n);
      mesh.count = 0;
      mesh.frustumCulled = false; // instances span the grid, not the cube at the origin
      scene.add(mesh);
      meshes.set(c, mesh);
    }
    return { name: p.name, masked: p.masked, grids, scene, meshes, classes: capacity };
  }

  // ---- page ----
  const view = el('view');
  const renderer = new T.WebGLRenderer({ antialias: !selftest, preserveDrawingBuffer: selftest });
  renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
  view.appendChild(renderer.domElement);
  const camera = new T.PerspectiveCamera(45, 1, 0.3, 2000);
  camera.up.set(0, 0, 1);
  let panels = [];
  const labels = [];
  const span = [NX * S, NY * S, NZ * S];
  const target = new T.Vector3(D.lower[0] + span[0] / 2, D.lower[1] + span[1] / 2, 0);
  // The start view: from behind and above the car's left, far enough back that the whole
  // grid fits a panel of any shape (narrow panels need more distance).
  const home = () => {
    const r = Math.max(span[0], span[1]);
    const { cols, rows } = layout();
    const aspect = (view.clientWidth / cols) / Math.max(view.clientHeight / rows, 1);
    const k = 1 / Math.min(1, Math.max(aspect, 0.35)) ** 0.85;
    camera.position.set(target.x - 0.72 * r * k, target.y - 0.52 * r * k, 0.6 * r * k);
    camera.lookAt(target);
  };
  const controls = new T.OrbitControls(camera, renderer.domElement);
  controls.target.copy(target);
  controls.update();


  function layout() {
    const n = Math.max(panels.length, 1);
    const cols = n <= 3 ? n : Math.ceil(Math.sqrt(n));
    return { cols, rows: Math.ceil(n / cols) };
  }

  function render() {
    const w = view.clientWidth;
    const h = view.clientHeight;
    const { cols, rows } = layout();
    const pw = Math.floor(w / cols);
    const ph = Math.floor(h / rows);
    camera.aspect = pw / Math.max(ph, 1);
    camera.updateProjectionMatrix();
    renderer.setScissorTest(true);
    panels.forEach((p, k) => {
      const cx = (k % cols) * pw;
      const cy = h - (Math.floor(k / cols) + 1) * ph; // WebGL counts rows from the bottom
      renderer.setViewport(cx, cy, pw - 2, ph - 2);
      renderer.setScissor(cx, cy, pw - 2, ph - 2);
      renderer.render(p.scene, camera);
      const label = labels[k];
      label.style.left = `${cx + 8}px`;
      label.style.top = `${h - cy - ph + 6}px`;
      label.textContent = '';
      const name = document.createElement('b');
      name.textContent = `${p.name} · ${D.horizons[state.h]}`;
      const count = document.createElement('small');
      count.textContent = `${p.shown.toLocaleString()} voxels shown, ${p.drawn.toLocaleString()} cubes drawn`;
      label.append(name, document.createElement('br'), count);
    });
  }

  function resize() {
    renderer.setSize(view.clientWidth, view.clientHeight, false);
    render();
  }

  function refill() {
    for (const p of panels) fill(p);
    el('hlabel').textContent = D.horizons[state.h];
    el('horizon').value = String(state.h);
    render();
  }

  function setHorizon(h) {
    state.h = Math.max(0, Math.min(D.horizons.length - 1, h));
    refill();
  }

  function buildLegend() {
    const present = new Map();
    for (const p of panels) for (const [c, n] of p.classes) present.set(c, (present.get(c) || 0) + n);
    const legend = el('legend');
    legend.textContent = '';
    for (const c of D.classes) {
      if (!present.has(c.id)) continue;
      const row = document.createElement('label');
      row.className = 'cls';
      const box = document.createElement('input');
      box.type = 'checkbox';
      box.checked = !state.hidden.has(c.id);
      box.dataset.cls = String(c.id);
      box.addEventListener('change', () => {
        if (box.checked) state.hidden.delete(c.id);
        else state.hidden.add(c.id);
        refill();
      });
      const sw = document.createElement('span');
      sw.className = 'sw';
      sw.style.background = `rgb(${c.rgb.join(',')})`;
      row.append(box, sw, document.createTextNode(c.name));
      legend.appendChild(row);
    }
  }

  function setAll(on) {
    state.hidden.clear();
    if (!on) for (const c of D.classes) state.hidden.add(c.id);
    for (const box of el('legend').querySelectorAll('input')) box.checked = on;
    refill();
  }

  function pixels() {
    render();
    const gl = renderer.getContext();
    const w = gl.drawingBufferWidth;
    const h = gl.drawingBufferHeight;
    const buf = new Uint8Array(w * h * 4);
    gl.readPixels(0, 0, w, h, gl.RGBA, gl.UNSIGNED_BYTE, buf);
    return buf;
  }

  function runSelftest(loadMs) {
    const near = (buf, i, rgb) => Math.abs(buf[i] - rgb[0]) <= 3 && Math.abs(buf[i + 1] - rgb[1]) <= 3
      && Math.abs(buf[i + 2] - rgb[2]) <= 3;
    setHorizon(0);
    const first = pixels();
    let drawnPx = 0;
    for (let i = 0; i < first.length; i += 4) if (!near(first, i, BACKGROUND)) drawnPx++;
    setHorizon(D.horizons.length - 1);
    const last = pixels();
    let changed = 0;
    for (let i = 0; i < first.length; i += 4) if (!near(first, i, [last[i], last[i + 1], last[i + 2]])) changed++;
    const total = first.length / 4;
    // interaction cost: frames drawn while the camera orbits (readPixels waits for each)
    const t0 = performance.now();
    const frames = 3;
    const up = new T.Vector3(0, 0, 1);
    for (let k = 0; k < frames; k++) {
      const v = camera.position.clone().sub(controls.target).applyAxisAngle(up, 0.05);
      camera.position.copy(controls.target).add(v);
      camera.lookAt(controls.target);
      pixels();
    }
    const frameMs = (performance.now() - t0) / frames;
    const result = {
      loadMs: Math.round(loadMs),
      frameMs: Math.round(frameMs * 10) / 10,
      pixels: total,
      drawnFraction: drawnPx / total,
      changedFraction: changed / total,
      panels: panels.map((p) => ({ name: p.name, drawn: p.drawn, shown: p.shown })),
      errors: window.__occErrors.slice(),
    };
    const pre = document.createElement('pre');
    pre.id = 'selftest';
    pre.textContent = JSON.stringify(result);
    document.body.appendChild(pre);
  }

  async function main() {
    el('title').textContent = D.title;
    el('subtitle').textContent = D.subtitle;
    document.title = D.title;
    const horizon = el('horizon');
    horizon.max = String(D.horizons.length - 1);
    horizon.addEventListener('input', () => setHorizon(Number(horizon.value)));
    const maskBox = el('mask');
    const anyMasked = D.panels.some((p) => p.masked);
    maskBox.parentElement.style.display = anyMasked ? '' : 'none';
    maskBox.addEventListener('change', () => {
      state.useMask = maskBox.checked;
      refill();
    });
    el('all').addEventListener('click', () => setAll(true));
    el('none').addEventListener('click', () => setAll(false));
    window.addEventListener('keydown', (e) => {
      if (e.target instanceof HTMLInputElement && e.target.type !== 'checkbox' && e.target.type !== 'range') return;
      const k = Number(e.key);
      if (k >= 1 && k <= D.horizons.length) setHorizon(k - 1);
      else if (e.key === 'ArrowRight') setHorizon(state.h + 1);
      else if (e.key === 'ArrowLeft') setHorizon(state.h - 1);
      else if (e.key === 'r' || e.key === 'R') {
        home();
        controls.target.copy(target);
        controls.update();
        render();
      } else return;
      e.preventDefault();
    });
    panels = [];
    for (const p of D.panels) {
      const grids = await Promise.all(p.frames.map((f, h) => inflate(f, `panel ${p.name}, ${D.horizons[h]}`)));
      panels.push(buildPanel(p, grids));
    }
    for (const p of panels) {
      const label = document.createElement('div');
      label.className = 'plabel';
      view.appendChild(label);
      labels.push(label);
    }
    buildLegend();
    controls.addEventListener('change', render);
    window.addEventListener('resize', resize);
    for (const p of panels) fill(p);
    home();
    controls.update();
    resize();
    const loadMs = performance.now();
    el('stats').textContent = `Drawn in ${Math.round(loadMs)} ms after the page started loading.`;
    if (selftest) runSelftest(loadMs);
  }

  main().catch((e) => {
    console.error(e);
    el('stats').textContent = `The viewer failed: ${e && e.message ? e.message : e}`;
    if (selftest) runSelftest(performance.now());
  });
})();
