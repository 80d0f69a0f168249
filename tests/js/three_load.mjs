// Load GLB files with three.js GLTFLoader inside headless Chromium and report what it sees.
//
// Usage: node tests/js/three_load.mjs [--render DIR] [--size WxH] FILE.glb [FILE.glb ...]
//
// Serves the repository's node_modules/three and the given files from an HTTP server bound to
// 127.0.0.1 (a free port), opens a page in /usr/bin/chromium (driven by playwright-core) that
// loads each file with GLTFLoader, and prints one JSON object on stdout:
//   {"results": [{"file", "ok", "error", "nodes": [names, depth-first], "parents": {name: parent},
//                 "userData": {name: extras}, "bounds": {name: [[minx,miny,minz],[maxx,maxy,maxz]]},
//                 "sceneBounds": [[...],[...]], "png": "<path>"|null}]}
// bounds are world-space axis-aligned boxes (metres) of each node with its descendants.
// With --render DIR each asset is also rendered (simple daylight scene, PBR, ground plane) to
// DIR/<file stem>.png. Exit status 0 when every file loaded, 1 otherwise, 2 on a usage error.
import { createServer } from 'node:http';
import { readFile, writeFile, mkdir } from 'node:fs/promises';
import { basename, dirname, extname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

const here = dirname(fileURLToPath(import.meta.url));
const repo = resolve(here, '..', '..');
const threeRoot = join(repo, 'node_modules', 'three');

const args = process.argv.slice(2);
let renderDir = null;
let size = [960, 640];
const files = [];
for (let i = 0; i < args.length; i++) {
  if (args[i] === '--render') renderDir = args[++i];
  else if (args[i] === '--size') size = args[++i].split('x').map(Number);
  else files.push(resolve(args[i]));
}
if (files.length === 0 || (renderDir === undefined)) {
  console.error('usage: node tests/js/three_load.mjs [--render DIR] [--size WxH] FILE.glb [...]');
  process.exit(2);
}

const PAGE = `<!doctype html><html><head><meta charset="utf-8">
<script type="importmap">{"imports": {"three": "/three/build/three.module.js", "three/addons/": "/three/examples/jsm/"}}</script>
</head><body style="margin:0"><canvas id="c" width="${size[0]}" height="${size[1]}"></canvas>
<script type="module">
import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { RoomEnvironment } from 'three/addons/environments/RoomEnvironment.js';
const box = (o) => { const b = new THREE.Box3().setFromObject(o, true); return [b.min.toArray(), b.max.toArray()]; };
window.inspectGlb = async (url, render) => {
  const gltf = await new GLTFLoader().loadAsync(url);
  const root = gltf.scene;
  root.updateMatrixWorld(true);
  const nodes = [], parents = {}, userData = {}, bounds = {};
  root.traverse((o) => {
    if (o === root) return;
    nodes.push(o.name);
    parents[o.name] = o.parent === root ? null : o.parent.name;
    if (o.userData && Object.keys(o.userData).length) userData[o.name] = o.userData;
    if (!o.isMesh) bounds[o.name] = box(o);
    else if (!(o.name in bounds)) bounds[o.name] = box(o);
  });
  const out = { nodes, parents, userData, bounds, sceneBounds: box(root), png: null };
  if (render) {
    // supersampling instead of MSAA: the software rasteriser's MSAA lets hidden edges bleed through
    const canvas = document.createElement('canvas');
    canvas.width = 2 * ${size[0]};
    canvas.height = 2 * ${size[1]};
    const renderer = new THREE.WebGLRenderer({ canvas, antialias: false, preserveDrawingBuffer: true,
      logarithmicDepthBuffer: true });
    renderer.outputColorSpace = THREE.SRGBColorSpace;
    renderer.toneMapping = THREE.NeutralToneMapping;
    const scene = new THREE.Scene();
    scene.background = new THREE.Color(0xdfe9f3);
    const pmrem = new THREE.PMREMGenerator(renderer);
    scene.environment = pmrem.fromScene(new RoomEnvironment(), 0.04).texture;
    scene.environmentIntensity = 0.7;
    scene.add(new THREE.HemisphereLight(0xffffff, 0x667755, 0.5));
    const sun = new THREE.DirectionalLight(0xffffff, 1.6);
    sun.position.set(5, 12, 10);
    scene.add(sun);
    const [lo, hi] = out.sceneBounds;
    const c = new THREE.Vector3((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2);
    const extent = Math.max(hi[0] - lo[0], hi[1] - lo[1], 1.0);
    const ground = new THREE.Mesh(new THREE.PlaneGeometry(extent * 6, extent * 6),
      new THREE.MeshStandardMaterial({ color: 0x7a7d80, roughness: 0.95 }));
    ground.rotation.x = -Math.PI / 2;
    ground.position.set(c.x, -0.001, c.z);
    scene.add(ground);
    scene.add(root);
    const dist = extent * 1.9;
    // near plane far out: the software renderer's depth buffer is coarse, and the board is 2 mm thick
    const cam = new THREE.PerspectiveCamera(35, canvas.width / canvas.height, dist * 0.3, dist * 6);
    cam.position.set(c.x - dist * 0.35, c.y + dist * 0.12, c.z + dist);
    cam.lookAt(c);
    renderer.render(scene, cam);
    const small = document.getElementById('c');
    const ctx = small.getContext('2d');
    ctx.imageSmoothingEnabled = true;
    ctx.imageSmoothingQuality = 'high';
    ctx.drawImage(canvas, 0, 0, small.width, small.height);
    out.png = small.toDataURL('image/png');
    renderer.dispose();
  }
  return out;
};
window.pageReady = true;
</script></body></html>`;

const MIME = { '.js': 'text/javascript', '.html': 'text/html', '.glb': 'model/gltf-binary' };
const served = new Map(files.map((f, i) => [`/asset/${i}.glb`, f]));
const server = createServer(async (req, res) => {
  const url = new URL(req.url, 'http://127.0.0.1');
  try {
    let body, type;
    if (url.pathname === '/' || url.pathname === '/index.html') {
      body = PAGE; type = MIME['.html'];
    } else if (served.has(url.pathname)) {
      body = await readFile(served.get(url.pathname)); type = MIME['.glb'];
    } else if (url.pathname.startsWith('/three/')) {
      const p = resolve(threeRoot, '.' + decodeURIComponent(url.pathname.slice('/three'.length)));
      if (!p.startsWith(threeRoot + '/')) throw Object.assign(new Error('forbidden'), { code: 403 });
      body = await readFile(p); type = MIME[extname(p)] || 'application/octet-stream';
    } else {
      throw Object.assign(new Error('not found'), { code: 404 });
    }
    res.writeHead(200, { 'content-type': type, 'cache-control': 'no-store' });
    res.end(body);
  } catch (err) {
    res.writeHead(err.code === 403 ? 403 : 404);
    res.end(String(err.message));
  }
});
await new Promise((ok) => server.listen(0, '127.0.0.1', ok));
const base = `http://127.0.0.1:${server.address().port}`;

const browser = await chromium.launch({
  executablePath: '/usr/bin/chromium',
  headless: true,
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
let allOk = true;
const results = [];
try {
  const page = await browser.newPage();
  const logs = [];
  page.on('console', (m) => logs.push(`${m.type()}: ${m.text()}`));
  page.on('pageerror', (e) => logs.push(`pageerror: ${e.message}`));
  await page.goto(`${base}/index.html`);
  await page.waitForFunction(() => window.pageReady === true, null, { timeout: 20000 });
  if (renderDir) await mkdir(renderDir, { recursive: true });
  for (let i = 0; i < files.length; i++) {
    const file = files[i];
    try {
      const r = await page.evaluate(([u, render]) => window.inspectGlb(u, render), [`/asset/${i}.glb`, !!renderDir]);
      if (r.png) {
        const png = join(renderDir, basename(file, extname(file)) + '.png');
        await writeFile(png, Buffer.from(r.png.split(',')[1], 'base64'));
        r.png = png;
      }
      results.push({ file, ok: true, error: null, ...r });
    } catch (err) {
      allOk = false;
      results.push({ file, ok: false, error: `${err.message.split('\n')[0]} ${logs.slice(-3).join(' | ')}` });
    }
  }
} finally {
  await browser.close();
  server.close();
}
// exitCode (not process.exit) so that a large report on a pipe is flushed completely
process.exitCode = allOk ? 0 : 1;
process.stdout.write(JSON.stringify({ results }) + '\n');
