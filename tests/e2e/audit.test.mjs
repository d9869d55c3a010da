// End-to-end test of the "Audit a planner" page (`?page=audit`) against a
// running `cadet serve --models fixtures --data <temp dir>` (CADET_URL,
// started by scripts/test-web.sh): playwright-core drives Debian's
// Chromium. A real audit of the 8 planted-head fixture frames streams in
// (progress, frame rows, bird's-eye view, summary, figures), a malformed
// frame is refused in words, a past run reopens from the history, and a
// 401 brings up the token field. Frames also come from a folder and by drag
// and drop, and a run is watched while it streams over a throttled link,
// through a dropped connection. Screenshots go to CADET_ARTIFACTS.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { copyFileSync, mkdirSync, mkdtempSync, readFileSync, readdirSync, rmSync, writeFileSync } from 'node:fs';
import http from 'node:http';
import { tmpdir } from 'node:os';
import { basename, dirname, join, resolve } from 'node:path';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';
import { ARTIFACTS, BASE_ARGS, URL, controlsOutsideSidebar, unnamedControls } from './common.mjs';

const ROOT = resolve(dirname(fileURLToPath(import.meta.url)), '..', '..');
const PLANTED = join(ROOT, 'fixtures', 'frames', 'planted');
const HIGHWAY = join(ROOT, 'fixtures', 'highway', 'frames');
const FRAMES = readdirSync(PLANTED).filter((f) => f.endsWith('.safetensors')).sort().map((f) => join(PLANTED, f));
const TRUNCATED = join(ROOT, 'fixtures', 'malformed', 'truncated.safetensors');
const NAN_BOX = join(ROOT, 'fixtures', 'malformed', 'nan_box.safetensors');

async function open(browser, query = '?page=audit') {
  const page = await browser.newPage({ viewport: { width: 1440, height: 1400 } });
  const errors = [];
  page.on('pageerror', (e) => { errors.push(e.message); console.log(`pageerror: ${e.message.slice(0, 500)}`); });
  page.on('console', (m) => { if (m.type() === 'error') console.log(`console error: ${m.text().slice(0, 500)}`); });
  await page.goto(URL + query);
  return { page, errors };
}

const rows = (page) => page.$$eval('#frame-table tbody tr', (r) => r.length);

/**
 * A proxy to `target` for one page: the first event stream of a run comes
 * through slowly (one NDJSON line every 150 ms) and breaks after 14 lines
 * (two frames in), as a flaky link would; everything else passes straight
 * through. `streams` lists each stream's `after`, `lastIdSent` the last
 * event id the broken stream wrote out. The break waits `BREAK_AFTER_MS`
 * after that last line, so the page has normally read it; a line still in
 * flight when a link breaks is lost with it (the browser errors the body
 * stream and drops what it had not yet handed to the page), so the page may
 * rightly resume from an earlier event than `lastIdSent` (CI saw 13 for 14
 * once, when the break followed the write at once).
 */
const BREAK_AFTER_MS = 300;

async function slowLink(target) {
  const streams = [];
  const link = { streams, lastIdSent: 0, url: '', close: () => {} };
  const server = http.createServer((req, res) => {
    const events = req.url.match(/^\/api\/audits\/[0-9a-f]+\/events(?:\?after=(\d+))?$/);
    const upstream = http.request({ host: target.hostname, port: target.port, path: req.url, method: req.method, headers: req.headers }, (up) => {
      res.writeHead(up.statusCode, up.headers);
      if (!events || streams.length > 1) {
        up.pipe(res);
        return;
      }
      let pending = '';
      let lines = 0;
      up.setEncoding('utf8');
      up.on('data', (text) => { pending += text; });
      const timer = setInterval(() => {
        const cut = pending.indexOf('\n');
        if (cut < 0) return;
        const line = pending.slice(0, cut + 1);
        pending = pending.slice(cut + 1);
        lines += 1;
        const last = lines === 14;
        if (last) clearInterval(timer);
        res.write(line, () => {
          link.lastIdSent = JSON.parse(line).id ?? link.lastIdSent;
          if (last) {
            // The link breaks mid-response, a while after this line went out.
            setTimeout(() => {
              up.destroy();
              res.socket.destroy();
            }, BREAK_AFTER_MS);
          }
        });
      }, 150);
      res.on('close', () => clearInterval(timer));
    });
    if (events) streams.push(Number(events[1] ?? 0));
    upstream.on('error', () => res.destroy());
    req.pipe(upstream);
  });
  await new Promise((ok) => server.listen(0, '127.0.0.1', ok));
  link.url = `http://127.0.0.1:${server.address().port}/`;
  link.close = () => { server.closeAllConnections(); server.close(); };
  return link;
}

test('audit a planner: upload, stream, summary, bird’s-eye view, errors, history', async () => {
  assert.equal(FRAMES.length, 8, 'the planted fixture frames');
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: BASE_ARGS });
  try {
    const { page, errors } = await open(browser);
    // The page switch, and the server's models in the select.
    assert.equal(await page.getAttribute('nav.pages a[aria-current=page]', 'href'), '?page=audit');
    await page.waitForSelector('#audit-model option[value=planted_head]', { state: 'attached', timeout: 30000 });
    await page.selectOption('#audit-model', 'planted_head');
    assert.match(await page.textContent('#audit-model-detail'), /cumulative waypoints.*agent_features \[1, N, 16\]/);

    // Frames through the file input; parameters by keyboard-typed values.
    await page.setInputFiles('#frame-files', FRAMES);
    await page.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('8 frame file(s)'));
    assert.equal(await page.$$eval('#file-list li', (l) => l.length), 8);
    await page.fill('#audit-theta', '0.45');
    await page.press('#audit-theta', 'Tab');
    await page.selectOption('#audit-removal', 'mask');

    // Start: the run streams in. Over a slow link (22 kB at 8 kB/s) the
    // Start button says how much of the upload is out.
    const cdp = await page.context().newCDPSession(page);
    await cdp.send('Network.enable');
    const link = (uploadThroughput) => cdp.send('Network.emulateNetworkConditions', { offline: false, latency: 0, downloadThroughput: -1, uploadThroughput });
    await link(8 * 1024);
    await page.click('#start-audit');
    await page.waitForFunction(() => /^uploading… \d+% of 2\d\.\d kB$/.test(document.querySelector('#start-audit')?.textContent ?? ''), null, { timeout: 30000 });
    await link(-1);
    await cdp.detach();
    await page.waitForSelector('#run-title code', { timeout: 30000 });
    await page.waitForFunction(() => document.querySelectorAll('#frame-table tbody tr').length === 8, null, { timeout: 60000 });
    await page.waitForSelector('#summary', { timeout: 60000 });
    assert.equal(await page.textContent('#run-status'), 'done');
    // The keyboard went with the run it started (the Start button was disabled under it);
    // a screen reader hears the run's end, not each of its 16 progress events.
    assert.equal(await page.evaluate(() => document.activeElement?.id), 'run-title');
    await page.waitForFunction(() => document.querySelector('#run-progress-words')?.textContent === 'Run done.');
    assert.equal(await page.$('#run .phases[aria-live]'), null, 'the progress bars are not a live region');
    assert.equal(await page.title(), 'Audit a planner — CADET');
    assert.equal(await page.getAttribute('#frame-table', 'aria-labelledby'), 'frames-title');
    assert.equal(await page.getAttribute('#progress-ablation', 'value'), '8');
    assert.equal(await page.getAttribute('#progress-masking', 'value'), '8');
    assert.equal(await page.$('#progress-dictionary'), null, 'a mask run has no dictionary pass');
    assert.match(await page.textContent('#run .sub'), /planted_head · 8 frame file\(s\) · θ 0\.45/);
    assert.deepEqual(await page.$$eval('#frame-table tbody tr:first-child td', (t) => t.map((c) => c.textContent.trim())).then((c) => c.slice(0, 4)),
      ['1', 'planted-000', 'sunny', '6']);
    // Plan correction: the distance between the base and the TCM plan's final waypoints, in metres.
    const corrections = await page.$$eval('#frame-table tbody td[data-value]', (t) => t.map((c) => Number(c.dataset.value)));
    assert.equal(corrections.length, 8);
    assert.ok(corrections.some((c) => c > 1) && corrections.every((c) => c >= 0), `plan corrections ${corrections}`);

    // The summary's numbers.
    const ratio = await page.textContent('#summary-influence tbody tr:nth-child(3) td:last-child');
    assert.match(ratio, /^\d+\.\d\d$/, `influence ratio "${ratio}"`);
    assert.ok(Number(ratio) > 1, 'causal agents move the plan more than spurious ones');
    const l2 = Number(await page.getAttribute('#summary-stp3 tbody tr:first-child td:nth-child(2)', 'data-value'));
    assert.ok(l2 > 0, `base L2 at 1 s (${l2})`);
    for (const id of ['uniad', 'internal', 'cost']) assert.ok(await page.$(`#summary-${id} tbody tr`), `summary table ${id}`);
    // Every summary table fits its cell, numbers in view, at common widths
    // (the cost table's Value column once hid behind a scroll bar at 1440 px).
    for (const width of [640, 1024, 1440, 1920]) {
      await page.setViewportSize({ width, height: 1400 });
      const pageWidth = await page.evaluate(() => document.documentElement.scrollWidth);
      assert.ok(pageWidth <= width, `the page is ${pageWidth} px wide in a ${width} px window`);
      if (width < 1024) continue; // a phone's width scrolls a wide table in its own box
      const clipped = await page.$$eval('#summary figure.table', (fs) => fs.filter((f) => f.scrollWidth > f.clientWidth + 1).map((f) => `${f.id} ${f.scrollWidth} > ${f.clientWidth} px`));
      assert.deepEqual(clipped, [], `summary tables wider than their cells at ${width} px`);
    }
    await page.setViewportSize({ width: 1440, height: 1400 });
    // The server's figures, fetched and shown.
    await page.waitForFunction(() => [...document.querySelectorAll('#figures img')].filter((i) => i.complete && i.naturalWidth > 0).length >= 3, null, { timeout: 30000 });
    assert.ok((await page.getAttribute('#figures img', 'alt')).length > 10, 'figures have alt text');

    // A frame row selects its frame; the bird's-eye view draws it.
    await page.click('#frame-table tbody tr:nth-child(3) button.link');
    await page.waitForFunction(() => document.querySelector('#bev-frame')?.textContent.startsWith('planted-002'));
    const drawn = await page.$$eval('#bev svg .agent', (a) => a.length);
    assert.ok(drawn >= 3, `agents drawn (${drawn})`);
    assert.ok(await page.$('#bev svg .plan-base polyline'), 'the base plan');
    assert.ok(await page.$('#bev svg .plan-tcm polyline'), 'the TCM plan');
    assert.equal(await page.$$eval('#bev svg .mark-flag', (m) => m.length), await page.textContent('#frame-table tbody tr:nth-child(3) td:nth-child(5)').then(Number));
    assert.equal(await page.$$eval('#agent-table tbody tr', (r) => r.length), 5);
    await page.focus('#bev-next'); // keyboard: the next frame by its button
    await page.keyboard.press('Enter');
    await page.waitForFunction(() => document.querySelector('#bev-frame')?.textContent.startsWith('planted-003'));
    // At the last frame the Next button is disabled: the focus moves to Previous, not to the page.
    await page.click('#frame-table tbody tr:nth-child(7) button.link');
    await page.waitForFunction(() => document.querySelector('#bev-frame')?.textContent.startsWith('planted-006'));
    await page.focus('#bev-next');
    await page.keyboard.press('Enter');
    await page.waitForFunction(() => document.querySelector('#bev-frame')?.textContent.startsWith('planted-007'));
    await page.waitForFunction(() => document.activeElement?.id === 'bev-prev', null, { timeout: 5000 });
    await page.click('#frame-table tbody tr:nth-child(4) button.link');
    // The frame table is one tab stop, the open frame's; the arrow keys,
    // Home and End walk the rows with the selection and the focus.
    assert.deepEqual(await page.$$eval('#frame-table tbody button', (b) => b.filter((x) => x.tabIndex >= 0).map((x) => x.closest('tr').dataset.index)), ['3']);
    await page.focus('#frame-table tbody tr[data-index="3"] button');
    await page.keyboard.press('ArrowDown');
    await page.waitForFunction(() => document.querySelector('#bev-frame')?.textContent.startsWith('planted-004'));
    assert.equal(await page.evaluate(() => document.activeElement?.closest('tr')?.dataset.index), '4', 'the focus follows the selection');
    await page.keyboard.press('End');
    await page.waitForFunction(() => document.querySelector('#bev-frame')?.textContent.startsWith('planted-007'));
    await page.keyboard.press('Home');
    await page.waitForFunction(() => document.querySelector('#bev-frame')?.textContent.startsWith('planted-000'));
    await page.keyboard.press('ArrowUp');
    assert.equal(await page.evaluate(() => document.activeElement?.closest('tr')?.dataset.index), '0', 'the first row stays');
    await page.keyboard.press('Tab');
    assert.notEqual(await page.evaluate(() => document.activeElement?.closest('#frame-table') !== null), true, 'one Tab leaves the table');
    await page.click('#frame-table tbody tr:nth-child(4) button.link');
    await page.click('#agent-table tbody tr:first-child button.link');
    await page.waitForSelector('#bev svg .mark-selected');
    await page.screenshot({ path: join(ARTIFACTS, 'audit-page.png'), fullPage: true });
    await page.locator('.bev').screenshot({ path: join(ARTIFACTS, 'audit-bev.png') });
    await page.locator('#summary').screenshot({ path: join(ARTIFACTS, 'audit-summary.png') });
    await page.locator('.side').screenshot({ path: join(ARTIFACTS, 'audit-side.png') });

    // Every control is named.
    const a11y = await unnamedControls(page);
    assert.ok(a11y.count > 20, `controls in the accessibility tree (${a11y.count})`);
    assert.deepEqual(a11y.unnamed, [], 'every control has an accessible name');
    assert.deepEqual(await controlsOutsideSidebar(page), [], 'every control lies inside the sidebar');

    // A malformed frame: refused, in words.
    await page.click('#clear-files');
    await page.setInputFiles('#frame-files', [TRUNCATED]);
    await page.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('1 frame file(s)'));
    await page.click('#start-audit');
    await page.waitForFunction(() => (document.querySelector('#audit-error')?.textContent ?? '').includes('truncated.safetensors'), null, { timeout: 30000 });
    const refused = await page.textContent('#audit-error');
    assert.match(refused, /^The server refused the audit: frame file `truncated\.safetensors`: not a valid safetensors file/);
    // Two bad files among good ones: both named, a line each.
    await page.click('#clear-files');
    await page.setInputFiles('#frame-files', [TRUNCATED, join(PLANTED, 'frame_000.safetensors'), NAN_BOX]);
    await page.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('3 frame file(s)'));
    await page.click('#start-audit');
    await page.waitForFunction(() => (document.querySelector('#audit-error')?.textContent ?? '').includes('nan_box.safetensors'), null, { timeout: 30000 });
    const lines = (await page.innerText('#audit-error')).split('\n');
    assert.equal(lines[0], 'The server refused the audit: 2 frame files were refused:', lines.join(' | '));
    // In the order they were sent: the page sends files in name order.
    assert.match(lines[1], /^frame file `nan_box\.safetensors`: tensor `agent_boxes` has a NaN/);
    assert.match(lines[2], /^frame file `truncated\.safetensors`: not a valid safetensors file/);
    await page.locator('.new-audit').screenshot({ path: join(ARTIFACTS, 'audit-error.png') });

    // The history: the run is listed; reopening it streams it again from the start.
    await page.waitForSelector('#history .run-entry.current');
    const id = await page.textContent('#run-title code');
    assert.equal(await page.getAttribute('#history .run-entry:first-child', 'data-id'), id);
    await page.goto(`${URL}?page=audit`);
    await page.waitForSelector('#history .run-entry');
    assert.ok(!(await page.$('#frame-table')), 'no run open on a fresh page');
    await page.click(`#history .run-entry[data-id="${id}"] .run-open`);
    await page.waitForFunction(() => document.querySelectorAll('#frame-table tbody tr').length === 8, null, { timeout: 30000 });
    await page.waitForSelector('#summary');
    assert.equal(await page.textContent('#summary-influence tbody tr:nth-child(3) td:last-child'), ratio, 'the same run, the same numbers');
    await page.waitForFunction((id) => new URLSearchParams(location.search).get('run') === id, id);
    // Deleting it by keyboard: the row and its button go, the keyboard goes
    // to the history's heading, and the page says which run was deleted.
    page.once('dialog', (d) => d.accept());
    await page.focus(`#history .run-entry[data-id="${id}"] button[aria-label^="Delete run"]`);
    await page.keyboard.press('Enter');
    await page.waitForFunction((id) => !document.querySelector(`#history .run-entry[data-id="${id}"]`), id, { timeout: 10000 });
    assert.equal(await page.textContent('#history-done'), `Run ${id} deleted.`);
    await page.waitForFunction(() => document.activeElement?.id === 'history-title', null, { timeout: 5000 });
    assert.ok(!(await page.$('#frame-table')), 'the deleted run is closed');
    assert.deepEqual(errors, [], 'no page errors');
  } finally {
    await browser.close();
  }
});

test('audit a planner: highway frames with a learned head, the far sign flagged and in view', async () => {
  // Issue 14: a user uploads highway frames and sees the sign flagged. The
  // frames of sign-only scene 0 from 20 s on: a roadside sign 90-125 m ahead,
  // beyond the view's least extent (60 m), which grows to take it in.
  const frames = readdirSync(HIGHWAY).filter((f) => /^sign-00-0(4|5)\d\.safetensors$/.test(f)).sort().map((f) => join(HIGHWAY, f));
  assert.ok(frames.length >= 3, `highway frames (${frames.length})`);
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: BASE_ARGS });
  try {
    const { page, errors } = await open(browser);
    await page.waitForSelector('#audit-model option[value=confounded_seed0]', { state: 'attached', timeout: 30000 });
    await page.selectOption('#audit-model', 'confounded_seed0');
    await page.setInputFiles('#frame-files', frames);
    await page.waitForFunction((n) => document.querySelector('#file-summary')?.textContent.startsWith(`${n} frame file(s)`), frames.length);
    await page.click('#start-audit');
    await page.waitForFunction((n) => document.querySelectorAll('#frame-table tbody tr').length === n, frames.length, { timeout: 60000 });
    await page.waitForSelector('#summary', { timeout: 60000 });
    const flags = await page.$$eval('#frame-table tbody tr td:nth-child(5)', (t) => t.map((c) => Number(c.textContent)));
    const row = flags.findIndex((n) => n > 0);
    assert.ok(row >= 0, `PCR flags a frame (${flags})`);
    await page.click(`#frame-table tbody tr:nth-child(${row + 1}) button.link`);
    await page.waitForFunction((k) => document.querySelector('#bev-frame')?.textContent.startsWith('sign-00-0') && document.querySelector('.bev .at')?.textContent.startsWith(`${k} /`), row + 1);
    // The flagged agent is the sign, drawn with its cross; nothing is left outside the view.
    const flagged = await page.$$eval('#agent-table tbody tr', (rs) => rs.filter((r) => r.textContent.includes('PCR flag')).map((r) => r.textContent));
    assert.ok(flagged.length > 0 && flagged.every((t) => t.includes('sign')), `the flags are signs: ${flagged}`);
    assert.equal(await page.$$eval('#bev svg .mark-flag', (m) => m.length), flagged.length);
    assert.doesNotMatch(await page.textContent('.bev'), /outside the view/);
    await page.locator('.bev').screenshot({ path: join(ARTIFACTS, 'audit-highway-bev.png') });
    assert.deepEqual(errors, [], 'no page errors');
  } finally {
    await browser.close();
  }
});

test('audit a planner: a 401 shows the token field, and the token is sent', async () => {
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: BASE_ARGS });
  try {
    const page = await browser.newPage({ viewport: { width: 1440, height: 900 } });
    const sent = [];
    const posted = [];
    let broken = false;
    // A server with --token, as the browser sees it: 401 until the right bearer token comes.
    await page.route('**/api/**', async (route) => {
      const auth = route.request().headers().authorization ?? '';
      sent.push(auth);
      if (route.request().method() === 'POST') posted.push(auth);
      // The first upload with the token meets a connection that breaks.
      if (route.request().method() === 'POST' && auth === 'Bearer s3cret' && !broken) {
        broken = true;
        await route.abort('connectionreset');
        return;
      }
      if (auth !== 'Bearer s3cret') {
        await route.fulfill({ status: 401, contentType: 'application/json',
          body: JSON.stringify({ error: { code: 'unauthorized', message: 'send `Authorization: Bearer <token>` (the server\'s --token)' } }) });
      } else {
        await route.continue();
      }
    });
    await page.goto(`${URL}?page=audit`);
    await page.waitForSelector('#api-token');
    assert.match(await page.textContent('#models-status'), /Could not list the models: send `Authorization: Bearer <token>`/);
    assert.equal(await page.getByLabel(/needs a token/).getAttribute('id'), 'api-token');
    await page.fill('#api-token', 's3cret');
    await page.press('#api-token', 'Enter');
    await page.waitForSelector('#audit-model option[value=planted_head]', { state: 'attached', timeout: 30000 });
    assert.ok(sent.includes('Bearer s3cret'), 'the token goes with the requests');
    // The upload (an XMLHttpRequest, for its progress) carries it too.
    await page.selectOption('#audit-model', 'planted_head');
    await page.setInputFiles('#frame-files', FRAMES);
    await page.click('#start-audit');
    // No server answered: the page says the audit was not sent (not that it was refused), and Start is back.
    await page.waitForFunction(() => (document.querySelector('#audit-error')?.textContent ?? '').startsWith('The audit was not sent: could not reach the server (POST api/audits): no answer came'), null, { timeout: 30000 });
    assert.equal(await page.textContent('#start-audit'), 'Start audit');
    await page.click('#start-audit');
    await page.waitForSelector('#run-title code', { timeout: 30000 });
    assert.ok(posted.length === 2 && posted.every((auth) => auth === 'Bearer s3cret'), posted.join(', '));
    assert.equal(await page.evaluate(() => sessionStorage.getItem('cadet-token')), 's3cret', 'kept for this tab');
    await page.screenshot({ path: join(ARTIFACTS, 'audit-token.png') });
  } finally {
    await browser.close();
  }
});

test('audit a planner: frames from a folder and by drag and drop; a run watched over a slow link that breaks', async () => {
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: BASE_ARGS });
  const dir = mkdtempSync(join(tmpdir(), 'cadet-e2e-folder-'));
  try {
    const { page, errors } = await open(browser);
    await page.waitForSelector('#audit-model option[value=planted_head]', { state: 'attached', timeout: 30000 });
    await page.selectOption('#audit-model', 'planted_head');
    const summary = () => page.textContent('#file-summary');

    // A folder: its frames, named with the folder; anything else is named as skipped.
    const folder = join(dir, 'planted');
    mkdirSync(folder);
    for (const f of FRAMES) copyFileSync(f, join(folder, basename(f)));
    writeFileSync(join(folder, 'notes.txt'), 'not a frame');
    await page.setInputFiles('#frame-folder', folder);
    await page.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('8 frame file(s)'));
    assert.match(await page.textContent('#file-note'), /skipped 1 that is not \.safetensors: planted\/notes\.txt/);
    assert.match(await page.textContent('#file-list li:first-child'), /planted\/frame_000\.safetensors/);

    // Dropped files (what a drag from the file manager delivers), onto the drop zone.
    await page.click('#clear-files');
    const dropped = FRAMES.slice(0, 3).map((f) => ({ name: basename(f), bytes: [...readFileSync(f)] }));
    await page.evaluate((files) => {
      const transfer = new DataTransfer();
      for (const f of files) transfer.items.add(new File([new Uint8Array(f.bytes)], f.name));
      transfer.items.add(new File(['# notes'], 'readme.md'));
      const zone = document.querySelector('#dropzone');
      for (const type of ['dragenter', 'dragover', 'drop']) {
        zone.dispatchEvent(new DragEvent(type, { dataTransfer: transfer, bubbles: true, cancelable: true }));
      }
    }, dropped);
    await page.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('3 frame file(s)'), null, { timeout: 10000 });
    assert.match(await page.textContent('#file-note'), /skipped 1 that is not \.safetensors: readme\.md/);
    // Dropping more adds to the list; a file of the same name replaces its copy.
    await page.setInputFiles('#frame-files', FRAMES);
    await page.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('8 frame file(s)'));
    assert.match(await summary(), /^8 frame file\(s\)/);

    // A slow link that breaks: the page is served through a proxy that
    // delivers the run's first event stream slowly and cuts it partway; the
    // page shows the run as it goes, reconnects after the last event it saw,
    // and ends with every frame once.
    // Clearing the files moves the focus to the file input, not to the page.
    await page.focus('#clear-files');
    await page.keyboard.press('Enter');
    await page.waitForFunction(() => document.activeElement?.id === 'frame-files', null, { timeout: 5000 });
    await page.setInputFiles('#frame-files', FRAMES);
    await page.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('8 frame file(s)'));
    const link = await slowLink(new globalThis.URL(URL));
    try {
      const viaProxy = await browser.newPage({ viewport: { width: 1440, height: 1400 } });
      viaProxy.on('pageerror', (e) => errors.push(e.message));
      await viaProxy.goto(`${link.url}?page=audit`);
      await viaProxy.waitForSelector('#audit-model option[value=planted_head]', { state: 'attached', timeout: 30000 });
      await viaProxy.selectOption('#audit-model', 'planted_head');
      await viaProxy.setInputFiles('#frame-files', FRAMES);
      await viaProxy.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('8 frame file(s)'));
      await viaProxy.click('#start-audit');
      await viaProxy.waitForFunction(() => {
        const n = document.querySelectorAll('#frame-table tbody tr').length;
        return n >= 1 && n < 8;
      }, null, { timeout: 60000, polling: 50 });
      const partway = await rows(viaProxy);
      // The run's buttons stay the same elements while events stream in, so
      // the keyboard can reach them (they were rebuilt on every event).
      const jsonl = await viaProxy.waitForSelector('#download-jsonl');
      await viaProxy.waitForFunction((n) => document.querySelectorAll('#frame-table tbody tr').length > n, partway, { timeout: 60000, polling: 50 });
      assert.ok(await jsonl.evaluate((b) => b.isConnected), 'the audit.jsonl button survived the next events');
      const masking = Number(await viaProxy.getAttribute('#progress-masking', 'value'));
      // Each frame's event comes just before its progress event.
      assert.ok(masking >= partway - 1 && masking <= partway && masking < 8, `the masking bar (${masking}) follows the rows (${partway}) while the run streams`);
      assert.ok(!(await viaProxy.$('#summary')), 'no summary before the stream has given it');
      await viaProxy.waitForFunction(() => /^planted_head · 8 frame file\(s\)/.test(document.querySelector('#run .sub')?.textContent ?? ''));
      await viaProxy.screenshot({ path: join(ARTIFACTS, 'audit-streaming.png'), fullPage: true });

      await viaProxy.waitForSelector('#summary', { timeout: 60000 });
      const ids = await viaProxy.$$eval('#frame-table tbody tr td:nth-child(2)', (t) => t.map((c) => c.textContent.trim()));
      assert.deepEqual(ids, FRAMES.map((_, i) => `planted-00${i}`), 'every frame once, in order, after the reconnect');
      assert.equal(await viaProxy.getAttribute('#progress-masking', 'value'), '8');
      assert.ok(link.streams.length >= 2, `the page reconnected (${link.streams.join(', ')})`);
      assert.equal(link.streams[0], 0, 'the first stream starts at the beginning');
      // It resumes, not restarts: after an event it got, at most the last one
      // the link wrote out (see slowLink). Asking after one it never stored
      // would lose events, which the every-frame-once check and the final
      // progress above catch; asking after an earlier one only repeats
      // events the page skips.
      assert.ok(link.streams[1] > 0 && link.streams[1] <= link.lastIdSent, `the reconnect asks for the events after one it got (${link.streams[1]}; the link wrote out ${link.lastIdSent})`);
      await viaProxy.waitForFunction(() => !(document.querySelector('#stream-note')?.textContent ?? '').trim());
      await viaProxy.close();
    } finally {
      link.close();
    }
    assert.deepEqual(errors, [], 'no page errors');
  } finally {
    rmSync(dir, { recursive: true, force: true });
    await browser.close();
  }
});

test('a link to a run that does not exist says so; a refusal goes when the parameters change; the summary says what the run used', async () => {
  const browser = await chromium.launch({ executablePath: '/usr/bin/chromium', args: BASE_ARGS });
  try {
    // No run shell that reads "queued" for a run the server does not have.
    const { page, errors } = await open(browser, '?page=audit&run=zzzz');
    await page.waitForFunction(() => (document.querySelector('#audit-error')?.textContent ?? '').includes('Run zzzz was not found'), null, { timeout: 30000 });
    assert.equal(await page.$('#run-title'), null, 'no run is shown');
    assert.equal(new globalThis.URL(page.url()).searchParams.get('run'), null, 'the link is dropped from the address');

    // A refusal of the parameters is of those parameters: it goes when they change.
    await page.waitForSelector('#audit-model option[value=planted_head]', { state: 'attached', timeout: 30000 });
    await page.selectOption('#audit-model', 'planted_head');
    await page.setInputFiles('#frame-files', FRAMES);
    await page.waitForFunction(() => document.querySelector('#file-summary')?.textContent.startsWith('8 frame file(s)'));
    await page.$eval('#audit-lambda', (e) => { e.value = ''; e.dispatchEvent(new Event('change', { bubbles: true })); });
    // (a number field holding text reads as empty, so the page cannot quote it)
    await page.waitForFunction(() => (document.querySelector('#audit-error')?.textContent ?? '').includes('λ stability weight: empty or not a number; kept 1'));
    // A value the core refuses marks its field, and the field is read with the reason.
    await page.fill('#audit-rho-lo', '0.7');
    await page.press('#audit-rho-lo', 'Tab');
    await page.waitForFunction(() => document.querySelector('#audit-rho-lo')?.getAttribute('aria-invalid') === 'true');
    assert.equal(await page.getAttribute('#audit-rho-hi', 'aria-invalid'), 'true', 'the gate order is about both');
    assert.equal(await page.getAttribute('#audit-theta', 'aria-invalid'), 'false');
    assert.match(await page.getAttribute('#audit-rho-lo', 'aria-describedby'), /audit-params-error/);
    // Start with them so goes to the first marked field; the reason is not said twice.
    await page.click('#start-audit');
    await page.waitForFunction(() => document.activeElement?.id === 'audit-rho-lo');
    assert.equal(await page.textContent('#audit-error'), 'Not started: a parameter above is not valid.');
    assert.match(await page.textContent('#audit-params-error'), /^Not valid: .*rho_lo/);
    await page.fill('#audit-rho-lo', '0.2');
    await page.press('#audit-rho-lo', 'Tab');
    await page.waitForFunction(() => document.querySelector('#audit-rho-lo')?.getAttribute('aria-invalid') === 'false');
    // Two refused at once are both marked.
    for (const [id, value] of [['#audit-lambda', '-1'], ['#audit-theta', '2']]) {
      await page.fill(id, value);
      await page.press(id, 'Tab');
    }
    await page.waitForFunction(() => ['#audit-lambda', '#audit-theta'].every((id) => document.querySelector(id)?.getAttribute('aria-invalid') === 'true'));
    await page.fill('#audit-lambda', '1');
    await page.press('#audit-lambda', 'Tab');
    await page.fill('#audit-theta', '0.4');
    await page.press('#audit-theta', 'Tab');
    await page.waitForFunction(() => (document.querySelector('#audit-error')?.textContent ?? '') === '');

    // The run's summary: its parameters and caveats beside the tables, as in
    // summary.md, and no caption that ends in a dash leading nowhere. This
    // run masks with the prototype dictionary, which the audit of a set offers.
    assert.deepEqual(await page.$$eval('#audit-removal option', (o) => o.map((x) => x.value)), ['mask', 'zero', 'mean', 'prototype']);
    await page.selectOption('#audit-removal', 'prototype');
    assert.match(await page.textContent('#audit-removal-hint'), /k-means dictionary of context prototypes/);
    await page.click('#start-audit');
    await page.waitForSelector('#summary', { timeout: 60000 });
    // Its dictionary pass is a phase of its own, between the two others.
    const bars = await page.$$eval('.phases .phase', (p) => p.map((x) => x.textContent.trim()));
    assert.equal(bars.length, 3, bars.join(' | '));
    assert.match(bars[1], /^2dictionary: k-means of the set's agent queries8 \/ 8 frames$/);
    assert.match(bars[2], /^3masking/);
    assert.equal(await page.getAttribute('#progress-dictionary', 'value'), '8');
    const notes = await page.textContent('#summary .summary-notes');
    assert.match(notes, /theta 0\.4, rho_lo 0\.2, rho_hi 0\.6.*TCM removal prototype/);
    assert.match(notes, /CSI-rho deletes the agents with rho < rho_lo/);
    const captions = await page.$$eval('#summary figcaption', (c) => c.map((x) => x.textContent.trim()));
    assert.ok(captions.length > 3 && captions.every((c) => !c.endsWith('—')), captions.join(' | '));
    await page.screenshot({ path: join(ARTIFACTS, 'audit-summary-notes.png'), fullPage: true });
    assert.deepEqual(errors, []);
  } finally {
    await browser.close();
  }
});
