// Open every page of a static dashboard site in headless Chromium and report what broke.
//
// Usage: node tests/report/check_site.mjs SITE_DIR [--shots DIR] [--only PAGE.html ...] [--width N] [--height N]
//
// Drives /usr/bin/chromium through playwright-core (a persistent context in a temporary
// user-data dir, no network: every request that is not file:// is aborted and reported).
// For each SITE_DIR/*.html page (or each --only page), loaded from file://, it records:
//   errors      console messages of type "error", uncaught page errors, failed requests
//   external    requests to anything but file:// (the site must work offline)
//   images      number of <img> elements; broken: those not complete or with naturalWidth 0
//   badLinks    <a href> targets (relative files) that do not exist
//   screenshot  DIR/<page>.png (full page) when --shots is given
// and prints one JSON object {"ok": bool, "pages": [...]} on stdout. Exit status 0 when every
// page is clean, 1 otherwise, 2 on a usage error.
import { existsSync } from 'node:fs';
import { mkdir, mkdtemp, readdir, rm } from 'node:fs/promises';
import { tmpdir } from 'node:os';
import { join, resolve } from 'node:path';
import { fileURLToPath, pathToFileURL } from 'node:url';
import { chromium } from 'playwright-core';

const args = process.argv.slice(2);
let site = null;
let shots = null;
let width = 1280;
let height = 900;
const only = [];
for (let i = 0; i < args.length; i++) {
  if (args[i] === '--shots') shots = resolve(args[++i]);
  else if (args[i] === '--width') width = Number(args[++i]);
  else if (args[i] === '--height') height = Number(args[++i]);
  else if (args[i] === '--only') only.push(args[++i]);
  else site = resolve(args[i]);
}
if (!site || !existsSync(site)) {
  console.error('usage: node tests/report/check_site.mjs SITE_DIR [--shots DIR] [--only PAGE.html ...] [--width N] [--height N]');
  process.exit(2);
}
const pages = only.length ? only : (await readdir(site)).filter((f) => f.endsWith('.html')).sort();
if (shots) await mkdir(shots, { recursive: true });

const profile = await mkdtemp(join(tmpdir(), 'signscale-chromium-'));
const context = await chromium.launchPersistentContext(profile, {
  executablePath: '/usr/bin/chromium',
  headless: true,
  viewport: { width, height },
  args: ['--headless', '--no-sandbox', '--disable-gpu', '--disable-quic', '--no-first-run',
    '--disable-background-networking', '--disable-component-update', '--disable-sync'],
});
const results = [];
let allOk = true;
try {
  for (const name of pages) {
    const page = await context.newPage();
    const errors = [];
    const external = [];
    page.on('console', (m) => { if (m.type() === 'error') errors.push(`console: ${m.text()}`); });
    page.on('pageerror', (e) => errors.push(`pageerror: ${e.message}`));
    page.on('requestfailed', (r) => {
      if (r.url().startsWith('file:')) errors.push(`requestfailed: ${r.url()} ${r.failure()?.errorText ?? ''}`);
    });
    await page.route('**/*', (route) => {
      const u = route.request().url();
      if (u.startsWith('file:') || u.startsWith('data:')) return route.continue();
      external.push(u);
      return route.abort();
    });
    const url = pathToFileURL(join(site, name)).href;
    let r;
    try {
      await page.goto(url, { waitUntil: 'load', timeout: 30000 });
      r = await page.evaluate(() => {
        const imgs = [...document.images];
        const broken = imgs.filter((i) => !i.complete || i.naturalWidth === 0).map((i) => i.getAttribute('src'));
        const links = [...document.querySelectorAll('a[href]')].map((a) => a.getAttribute('href'))
          .filter((h) => h && !h.startsWith('#'));
        return { title: document.title, images: imgs.length, broken, links,
          minWidth: imgs.length ? Math.min(...imgs.map((i) => i.naturalWidth)) : null };
      });
    } catch (err) {
      errors.push(`load: ${err.message.split('\n')[0]}`);
      r = { title: null, images: 0, broken: [], links: [], minWidth: null };
    }
    const badLinks = r.links.filter((h) => {
      if (/^[a-z]+:/i.test(h)) return true; // absolute URLs are not allowed in the site
      const target = fileURLToPath(new URL(h.split('#')[0], url));
      return !existsSync(target);
    });
    let screenshot = null;
    if (shots) {
      screenshot = join(shots, name.replace(/\.html$/, '.png'));
      await page.screenshot({ path: screenshot, fullPage: true });
    }
    const ok = errors.length === 0 && external.length === 0 && r.broken.length === 0 && badLinks.length === 0;
    allOk &&= ok;
    results.push({ page: name, ok, title: r.title, errors, external, images: r.images, broken: r.broken,
      minWidth: r.minWidth, badLinks, screenshot });
    await page.close();
  }
} finally {
  await context.close();
  await rm(profile, { recursive: true, force: true });
}
process.exitCode = allOk ? 0 : 1;
process.stdout.write(JSON.stringify({ ok: allOk, pages: results }) + '\n');
