// Entry point: sign-in, role-aware navigation, and a hash router over the views.
import { ApiError, csrfToken, get, post, setCsrfToken } from "./api.js";
import { field, h, put, showError } from "./ui.js";
import * as admin from "./views/admin.js";
import * as campaigns from "./views/campaigns.js";
import * as compare from "./views/compare.js";
import * as estimations from "./views/estimations.js";
import * as help from "./views/help.js";
import * as measurements from "./views/measurements.js";
import * as regions from "./views/regions.js";
import * as schedules from "./views/schedules.js";
import * as studies from "./views/studies.js";
import * as vehicles from "./views/vehicles.js";

const main = document.getElementById("main");
const nav = document.getElementById("nav");
const whoami = document.getElementById("whoami");

// [hash pattern, view, nav section]; the first match wins.
const ROUTES = [
  [/^#\/campaigns\/new$/, campaigns.renderForm, "campaigns"],
  [/^#\/campaigns\/(\d+)$/, campaigns.renderDetail, "campaigns"],
  [/^#\/campaigns\/(\d+)\/schedule$/, schedules.renderForm, "campaigns"],
  [/^#\/schedules\/(\d+)$/, schedules.renderDetail, "campaigns"],
  [/^#\/campaigns$/, campaigns.renderList, "campaigns"],
  [/^#\/studies\/new$/, studies.renderForm, "studies"],
  [/^#\/studies\/(\d+)$/, studies.renderDetail, "studies"],
  [/^#\/studies$/, studies.renderList, "studies"],
  [/^#\/compare\/(\d+)$/, compare.renderComparison, "compare"],
  // "#/compare?ids=3,5": the campaign list's "Compare selected".
  [/^#\/compare(?:\?(.*))?$/, compare.renderCompare, "compare"],
  [/^#\/help(?:\/([a-z]+))?$/, help.renderHelp, "help"],
  [/^#\/regions\/(\d+)$/, regions.renderRegion, "regions"],
  [/^#\/regions$/, regions.renderList, "regions"],
  [/^#\/vehicles$/, vehicles.render, "vehicles"],
  [/^#\/measurements\/(\d+)$/, measurements.renderDetail, "measurements"],
  [/^#\/measurements$/, measurements.renderList, "measurements"],
  [/^#\/estimations\/(\d+)$/, estimations.renderDetail, "measurements"],
  [/^#\/estimations$/, estimations.renderList, "measurements"],
  [/^#\/admin$/, admin.render, "admin", true],
];

const SECTIONS = [
  ["campaigns", "Campaigns"],
  ["compare", "Compare"],
  ["studies", "Studies"],
  ["regions", "Regions"],
  ["vehicles", "Vehicles"],
  ["measurements", "Measurements"],
  ["admin", "Admin", true],
  ["help", "Help"],
];

let ctx = null;
let leaving = [];

function buildNav() {
  put(
    nav,
    SECTIONS.filter(([, , adminOnly]) => !adminOnly || ctx.isAdmin).map(([key, text]) =>
      h("a", { href: `#/${key}`, dataset: { section: key } }, text),
    ),
  );
  nav.hidden = false;
  const out = h("button", { type: "button" }, "Sign out");
  out.addEventListener("click", signOut);
  put(whoami, h("span", {}, `${ctx.me.username} (${ctx.me.role})`), out);
  whoami.hidden = false;
}

async function signOut() {
  try {
    await post("/auth/logout");
  } catch {
    // The cookie may already be gone; signing in again is the way forward either way.
  }
  setCsrfToken(null);
  ctx = null;
  history.replaceState(null, "", "/");
  start();
}

function renderSignIn(message) {
  nav.hidden = true;
  whoami.hidden = true;
  const user = field("User name", h("input", { name: "username", autocomplete: "username", required: true }));
  const pass = field(
    "Password",
    h("input", { name: "password", type: "password", autocomplete: "current-password", required: true }),
  );
  const error = h("p", { class: "error", role: "alert" }, message || "");
  const form = h(
    "form",
    { class: "panel signin", "aria-labelledby": "signin-title" },
    h("h1", { id: "signin-title" }, "Sign in to roadload"),
    user.wrap,
    pass.wrap,
    h("button", { class: "primary", type: "submit" }, "Sign in"),
    error,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    showError(error, null);
    try {
      const session = await post("/auth/session", { username: user.input.value, password: pass.input.value });
      setCsrfToken(session.csrf_token);
      await start();
    } catch (err) {
      showError(error, err, pass.input);
      pass.input.focus();
    }
  });
  put(main, form);
  user.input.focus();
}

let current = 0; // the number of the latest navigation

async function route() {
  for (const fn of leaving) fn();
  leaving = [];
  const mine = ++current;
  routed = location.hash;
  const hash = location.hash || "#/campaigns";
  for (const [pattern, view, section, adminOnly] of ROUTES) {
    const m = hash.match(pattern);
    if (!m) continue;
    for (const a of nav.querySelectorAll("a")) {
      if (a.dataset.section === section) a.setAttribute("aria-current", "page");
      else a.removeAttribute("aria-current");
    }
    // Each navigation renders into a container of its own: a slower, earlier one that
    // finishes late then fills a container no longer on the page instead of this one.
    const target = h("div");
    put(main, target);
    if (adminOnly && !ctx.isAdmin) {
      put(target, h("h1", {}, "Not available"), h("p", {}, "This page is for administrators."));
      return;
    }
    const viewCtx = {
      ...ctx,
      // A listener registered by a superseded view is stopped at once.
      onLeave: (fn) => (mine === current ? leaving.push(fn) : fn()),
    };
    try {
      await view(target, viewCtx, ...m.slice(1));
    } catch (err) {
      if (mine !== current) return;
      if (err instanceof ApiError && err.status === 401) return renderSignIn("Your session ended; sign in again.");
      target.append(h("p", { class: "error", role: "alert" }, err.message || String(err)));
    }
    if (mine !== current) return;
    // Move focus to the new page's heading so keyboard and screen-reader users start there.
    const heading = main.querySelector("h1");
    if (heading && !main.contains(document.activeElement)) {
      heading.tabIndex = -1;
      heading.focus({ preventScroll: true });
    }
    return;
  }
  location.hash = "#/campaigns";
}

async function start() {
  // The cookie outlives the tab, the CSRF token (needed for every change) lives in the tab:
  // a new tab asks the server for its session's token, and signs in only without a session.
  if (!csrfToken()) {
    try {
      setCsrfToken((await get("/auth/session")).csrf_token);
    } catch (err) {
      return renderSignIn(err instanceof ApiError && (err.status === 401 || err.status === 400) ? "" : err.message);
    }
  }
  let me;
  try {
    me = await get("/auth/me");
  } catch (err) {
    setCsrfToken(null);
    return renderSignIn(err instanceof ApiError && err.status === 401 ? "" : err.message);
  }
  ctx = {
    me,
    canWrite: me.scope === "write" || me.scope === "admin",
    isAdmin: me.scope === "admin",
    onLeave: (fn) => leaving.push(fn),
    go: (hash) => {
      if (location.hash === hash) route();
      else location.hash = hash;
    },
  };
  buildNav();
  await route();
}

let routed = null; // the hash of the latest navigation
window.addEventListener("hashchange", () => {
  // A hash set twice in a row (the first route's redirect landing after a link) would render
  // the same page again and drop what was typed into it; ctx.go refreshes on purpose instead.
  if (ctx && location.hash !== routed) route();
});
start();
