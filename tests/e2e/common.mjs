// What both e2e suites share: where the server and the artefacts are, how
// Chromium is started, and the accessibility check of the controls.
import { mkdirSync } from 'node:fs';

export const URL = process.env.CADET_URL ?? 'http://127.0.0.1:8080/';
export const ARTIFACTS = process.env.CADET_ARTIFACTS ?? 'artifacts';
mkdirSync(ARTIFACTS, { recursive: true });
export const BASE_ARGS = ['--no-sandbox', '--headless', '--disable-background-networking', '--disable-component-update', '--disable-sync', '--no-first-run'];

// Roles of the accessibility tree a user operates.
const CONTROL_ROLES = new Set(['button', 'slider', 'spinbutton', 'combobox', 'textbox', 'checkbox', 'radio', 'link', 'listbox', 'switch', 'menuitem', 'tab']);

/** The user-operable nodes of the accessibility tree that have no name. */
export async function unnamedControls(page) {
  const cdp = await page.context().newCDPSession(page);
  const { nodes } = await cdp.send('Accessibility.getFullAXTree');
  await cdp.detach();
  const controls = nodes.filter((n) => !n.ignored && CONTROL_ROLES.has(n.role?.value));
  return { count: controls.length, unnamed: controls.filter((n) => !(n.name?.value ?? '').trim()).map((n) => `${n.role.value} #${n.backendDOMNodeId}`) };
}

/** The controls of the page's sidebars that stick out of them (a select as
 * wide as its longest option once ran out of the 250 px sidebar). */
export async function controlsOutsideSidebar(page) {
  return page.evaluate(() => [...document.querySelectorAll('.side')].flatMap((side) => {
    const right = side.getBoundingClientRect().right;
    return [...side.querySelectorAll('input, select, button, textarea')]
      .map((el) => [el, el.getBoundingClientRect()])
      .filter(([, r]) => r.width > 0 && r.right > right + 0.5)
      .map(([el, r]) => `${el.tagName.toLowerCase()}#${el.id} ends at ${Math.round(r.right)} px, the sidebar at ${Math.round(right)}`);
  }));
}
