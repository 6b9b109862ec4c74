// Admin: users and roles, API keys (the secret is shown once), the audit log.
import { del, get, getAll, patch, post } from "../api.js";
import { announce, field, h, put, showError, table, when } from "../ui.js";
import { placeErrors } from "./campaigns.js";

const ROLES = ["viewer", "engineer", "admin"];
const AUDIT_PAGE = 50;

export async function render(main, ctx) {
  const users = h("section", { id: "users" });
  const keys = h("section", { id: "keys" });
  const audit = h("section", { id: "audit" });
  put(main, h("h1", {}, "Administration"), users, keys, audit);
  await Promise.all([renderUsers(users, ctx), renderKeys(keys, ctx), renderAudit(audit, 0)]);
}

async function renderUsers(el, ctx) {
  const users = await getAll("/users");
  const rowError = h("p", { class: "error", role: "alert" });
  const rows = users.map((u) => {
    const role = h("select", { "aria-label": `Role of ${u.username}` }, ROLES.map((r) => h("option", { value: r, selected: r === u.role }, r)));
    const disabled = h("input", { type: "checkbox", checked: u.disabled, "aria-label": `${u.username} disabled` });
    const save = async (changes) => {
      showError(rowError, null);
      try {
        await patch(`/users/${u.id}`, changes);
        announce(`${u.username} updated`);
      } catch (err) {
        showError(rowError, { message: `${u.username}: ${err.message}` });
        await renderUsers(el, ctx);
      }
    };
    role.addEventListener("change", () => save({ role: role.value }));
    disabled.addEventListener("change", () => save({ disabled: disabled.checked }));
    return [`${u.username} (#${u.id})`, role, disabled, when(u.created_at)];
  });
  const fields = {
    username: field("User name", h("input", { name: "username", autocomplete: "off" })),
    password: field("Password", h("input", { name: "password", type: "password", autocomplete: "new-password" }), "at least 8 characters"),
    role: field("Role", h("select", { name: "role" }, ROLES.map((r) => h("option", { value: r }, r)))),
  };
  const error = h("p", { class: "error", role: "alert" });
  const form = h(
    "form",
    { class: "panel", novalidate: true, "aria-label": "New user" },
    h("div", { class: "row" }, Object.values(fields).map((f) => f.wrap), h("button", { class: "primary", type: "submit" }, "Create user")),
    error,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const f of Object.values(fields)) showError(f.error, null, f.input);
    showError(error, null);
    try {
      await post("/users", { username: fields.username.input.value.trim(), password: fields.password.input.value, role: fields.role.input.value });
      announce("User created");
      await renderUsers(el, ctx);
    } catch (err) {
      placeErrors(err, fields, error);
    }
  });
  put(el, h("h2", {}, "Users and roles"), table(null, ["User", "Role", "Disabled", "Created"], rows), rowError, form);
}

async function renderKeys(el, ctx, justIssued) {
  const [keys, users] = await Promise.all([getAll("/api-keys"), getAll("/users")]);
  const userName = Object.fromEntries(users.map((u) => [u.id, u.username]));
  const error = h("p", { class: "error", role: "alert" });
  const rows = keys.map((k) => {
    const revoke = h("button", { type: "button", class: "danger" }, "Revoke");
    revoke.addEventListener("click", async () => {
      try {
        await del(`/api-keys/${k.id}`);
        await renderKeys(el, ctx);
      } catch (err) {
        showError(error, err);
      }
    });
    return [`${k.name} (${k.prefix}…)`, userName[k.owner_id] || `#${k.owner_id}`, k.scope, when(k.created_at), k.last_used_at ? when(k.last_used_at) : "never", k.revoked_at ? `revoked ${when(k.revoked_at)}` : revoke];
  });
  const fields = {
    name: field("Key name", h("input", { name: "name" })),
    scope: field("Scope", h("select", { name: "scope" }, ["read", "write", "admin"].map((s) => h("option", { value: s }, s)))),
    owner_id: field("Owner", h("select", { name: "owner_id" }, users.map((u) => h("option", { value: u.id, selected: u.id === ctx.me.id }, u.username)))),
  };
  const formError = h("p", { class: "error", role: "alert" });
  const form = h(
    "form",
    { class: "panel", novalidate: true, "aria-label": "Issue an API key" },
    h("div", { class: "row" }, Object.values(fields).map((f) => f.wrap), h("button", { class: "primary", type: "submit" }, "Issue key")),
    formError,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const f of Object.values(fields)) showError(f.error, null, f.input);
    showError(formError, null);
    try {
      const made = await post("/api-keys", { name: fields.name.input.value.trim(), scope: fields.scope.input.value, owner_id: Number(fields.owner_id.input.value) });
      await renderKeys(el, ctx, made);
    } catch (err) {
      placeErrors(err, fields, formError);
    }
  });
  put(
    el,
    h("h2", {}, "API keys"),
    justIssued
      ? h(
          "div",
          { class: "panel", role: "status" },
          h("p", {}, `Key “${justIssued.name}” issued. Copy it now: it is shown only this once.`),
          h("p", { class: "secret", id: "new-key" }, justIssued.key),
        )
      : null,
    table(null, ["Key", "Owner", "Scope", "Created", "Last used", "State"], rows),
    error,
    form,
  );
}

// The audit log's first page refreshes itself while it is shown: new entries appear without
// a reload. Older pages stay still (new entries would shift them under the reader).
const AUDIT_POLL_MS = 3000;
let auditShown = 0; // which renderAudit call owns the section: an older one stops polling

// No actor: a failed sign-in came from someone not signed in; anything else is the system's
// (the seed, the reaper).
function actorOf(entry) {
  if (entry.actor_id !== null) return entry.actor_name;
  return entry.action === "user.login_failed" ? "anonymous" : "system";
}

function auditTable(page, offset) {
  return table(
    `Entries ${page.total === 0 ? 0 : offset + 1}–${offset + page.items.length} of ${page.total}, newest first`,
    ["When", "Actor", "Action", "Object", "Detail"],
    page.items.map((a) => [when(a.at), actorOf(a), a.action, `${a.object_type} ${a.object_id ?? ""}`, JSON.stringify(a.detail)]),
  );
}

async function renderAudit(el, offset, filters = {}) {
  const shown = ++auditShown;
  const query = { limit: AUDIT_PAGE, offset, ...filters };
  let page = await get("/audit", query);
  const action = field("Action", h("input", { name: "action", value: filters.action || "", placeholder: "e.g. dataset_version.create" }));
  const objectType = field("Object type", h("input", { name: "object_type", value: filters.object_type || "" }));
  const error = h("p", { class: "error", role: "alert" });
  const form = h("form", { class: "row", "aria-label": "Filter the audit log" }, action.wrap, objectType.wrap, h("button", { type: "submit" }, "Filter"));
  const current = () => ({ action: action.input.value.trim() || undefined, object_type: objectType.input.value.trim() || undefined });
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    renderAudit(el, 0, current()).catch((err) => showError(error, err));
  });
  const older = h("button", { type: "button", disabled: offset + AUDIT_PAGE >= page.total }, "Older");
  const newer = h("button", { type: "button", disabled: offset === 0 }, "Newer");
  older.addEventListener("click", () => renderAudit(el, offset + AUDIT_PAGE, filters));
  newer.addEventListener("click", () => renderAudit(el, Math.max(0, offset - AUDIT_PAGE), filters));
  // Not a live region itself (a redrawn table would be read out whole): a count is announced.
  const entries = h("div", {}, auditTable(page, offset));
  const live = offset === 0 ? h("p", { class: "hint" }, `Updated live, every ${AUDIT_POLL_MS / 1000} s.`) : null;
  put(el, h("h2", {}, "Audit log"), form, error, live, entries, h("div", { class: "actions" }, newer, older));
  if (offset !== 0) return;
  const newest = (p) => (p.items.length ? p.items[0].id : null);
  const poll = async () => {
    // Gone (another view, another page or filter of this one): stop.
    if (shown !== auditShown || !el.isConnected) return;
    if (document.visibilityState !== "hidden") {
      try {
        const next = await get("/audit", query);
        if (shown !== auditShown || !el.isConnected) return;
        // Only the table is redrawn, and only when it changed: the filter being typed stays.
        if (newest(next) !== newest(page) || next.total !== page.total) {
          const added = next.total - page.total;
          if (added > 0) announce(`${added} new audit ${added === 1 ? "entry" : "entries"}`);
          page = next;
          put(entries, auditTable(page, 0));
          older.disabled = AUDIT_PAGE >= page.total;
        }
        showError(error, null);
      } catch (err) {
        showError(error, err);
      }
    }
    setTimeout(poll, AUDIT_POLL_MS);
  };
  setTimeout(poll, AUDIT_POLL_MS);
}
