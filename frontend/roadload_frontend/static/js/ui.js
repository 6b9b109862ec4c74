// Small DOM helpers shared by the views. Text always goes in as text nodes (never as HTML), so
// names and error messages from the API cannot inject markup.

let uid = 0;
/** A page-unique id for label/field and error/field associations. */
export function nextId(prefix = "f") {
  uid += 1;
  return `${prefix}-${uid}`;
}

/** Create an element: h("a", {href: "#/x", class: "button"}, "text", child, …). */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith("on") && typeof v === "function") el.addEventListener(k.slice(2), v);
    else if (k === "class") el.className = v;
    else if (k === "dataset") Object.assign(el.dataset, v);
    else if (k in el && typeof v !== "string") el[k] = v;
    else el.setAttribute(k, v === true ? "" : String(v));
  }
  append(el, children);
  return el;
}

function append(el, children) {
  for (const c of children.flat(Infinity)) {
    if (c === undefined || c === null || c === false) continue;
    el.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
}

/** Replace an element's children. */
export function put(el, ...children) {
  el.replaceChildren();
  append(el, children);
  return el;
}

// The form's label of each canonical field name the API reports (errors[].field, or a name in
// a message): filled by `field` from its inputs' names, and by views for names no input has.
const LABELS = new Map();

/** Name the label of canonical API field names the form shows under other names. */
export function registerLabels(labels) {
  for (const [name, text] of Object.entries(labels)) LABELS.set(name, text);
}

/** The dashboard's label of an API field name ("simulations_per_situation" → "Simulated customers N"). */
export function fieldLabel(name) {
  return LABELS.get(name) || String(name).replaceAll("_", " ");
}

/**
 * An API message in the dashboard's words: field names as the form labels them, no request
 * part ("body.password: …"), no endpoint or HTTP verb, no command-line flag. The server's
 * own messages avoid these; this is for what a client's request schema still says.
 */
export function plainWords(text) {
  let out = String(text);
  out = out.replace(/\b(?:body|query|path|metadata)\.([A-Za-z_][\w]*)(?:\.[\w%]+)*/g, (_, name) => fieldLabel(name));
  out = out.replace(/\s*\b(?:with |by |using )?(?:GET|POST|PATCH|PUT|DELETE) \/[\w/{}.%-]*/g, "");
  out = out.replace(/(^|[\s(])--([a-z][\w-]*)/g, (_, pre, flag) => `${pre}the ${flag.replaceAll("-", " ")} choice`);
  // The service's limits are named by their environment variables for the admin; the form's
  // user only needs the limit itself ("… on this service").
  out = out.replace(/\s*\(ROADLOAD_[A-Z_]+\)/g, "");
  // Longest names first: "speed_min_kmh" before "speed".
  const names = [...LABELS.keys()].filter((n) => n.includes("_")).sort((a, b) => b.length - a.length);
  for (const n of names) out = out.replace(new RegExp(`\\b${n}\\b`, "g"), LABELS.get(n));
  return out;
}

/** A field name of one API error: `field`, else the name in its `loc` ("body.name"). */
export function errorField(e) {
  if (e.field) return e.field;
  const parts = String(e.loc || "").split(".").filter(Boolean);
  if (parts.length && ["body", "query", "path", "metadata"].includes(parts[0])) parts.shift();
  return parts[0] || null;
}

/** The text of an error for the user: each field's messages under its label, in plain words. */
export function errorText(err) {
  if (!err) return "";
  const list = (err.errors || []).filter((e) => e.message || e.msg);
  if (!list.some((e) => errorField(e))) return plainWords(err.message || String(err));
  return list
    .map((e) => {
      const name = errorField(e);
      const msg = plainWords(e.message || e.msg);
      // A message naming its own field ("N must be at most …") needs no label before it.
      return !name || msg.includes(fieldLabel(name)) ? msg : `${fieldLabel(name)}: ${msg}`;
    })
    .join("; ");
}

/**
 * A labelled field: returns {wrap, input, error}; the error text is tied to the input and
 * cleared as soon as the user changes the input (a fixed field shows no stale error).
 */
export function field(labelText, input, hintText) {
  const id = input.id || nextId("in");
  input.id = id;
  const error = h("p", { class: "error", id: `${id}-err`, role: "alert" });
  const hint = hintText ? h("span", { class: "hint", id: `${id}-hint` }, hintText) : null;
  input.setAttribute("aria-describedby", [hint && hint.id, error.id].filter(Boolean).join(" "));
  const wrap = h("div", { class: "field" }, h("label", { for: id }, labelText), hint, input, error);
  const name = input.getAttribute("name");
  if (name && !LABELS.has(name)) LABELS.set(name, String(labelText));
  const clear = () => showError(error, null, input);
  input.addEventListener("input", clear);
  input.addEventListener("change", clear);
  return { wrap, input, error };
}

/** Show an API error (or clear it with null) in `target`, marking `input` invalid if given. */
export function showError(target, err, input) {
  target.textContent = errorText(err);
  if (input) input.setAttribute("aria-invalid", err ? "true" : "false");
}

/** A status line for an action (role=status so screen readers hear it). */
export function statusLine() {
  return h("p", { class: "ok", role: "status" });
}

/** Announce a short message to screen readers. */
export function announce(text) {
  const el = document.getElementById("announce");
  if (el) el.textContent = text;
}

const SUPERSCRIPT = { "0": "⁰", "1": "¹", "2": "²", "3": "³", "4": "⁴", "5": "⁵", "6": "⁶", "7": "⁷", "8": "⁸", "9": "⁹", "-": "⁻" };

/** `m·10ⁿ` with `digits` significant digits: "1.33·10¹²", never "1.33e+12" nor Plotly's "1.3T". */
function powerOfTen(v, digits) {
  const [mantissa, exponent] = v.toExponential(digits - 1).split("e");
  const n = String(Number(exponent)).replace(/[-0-9]/g, (c) => SUPERSCRIPT[c]);
  return `${mantissa}·10${n}`;
}

/**
 * Numbers as engineers read them: "1.33·10¹²" outside 0.01 … 10 000, plain inside it, to
 * `digits` significant digits. The server's figures write hover labels the same way
 * (roadload_service.campaigns.plots.engineering).
 */
export function sci(x, digits = 3) {
  if (x === null || x === undefined || Number.isNaN(Number(x))) return "–";
  const v = Number(x);
  if (!Number.isFinite(v)) return "–";
  if (v === 0 || (Math.abs(v) >= 1e-2 && Math.abs(v) < 1e4)) return String(Number(v.toPrecision(digits)));
  return powerOfTen(v, digits);
}

/** A measured value to `digits` significant digits, powers of ten only when very large or small. */
export function num(x, digits = 4) {
  if (x === null || x === undefined || Number.isNaN(Number(x))) return "–";
  const v = Number(x);
  if (v !== 0 && (Math.abs(v) >= 1e6 || Math.abs(v) < 1e-3)) return powerOfTen(v, digits);
  return String(Number(v.toPrecision(digits)));
}

/** A ratio as a percentage to 3 significant digits: 0.0123 → "1.23 %". */
export function percent(x) {
  if (x === null || x === undefined || Number.isNaN(Number(x))) return "–";
  return `${sci(100 * Number(x))} %`;
}

export function km(x) {
  if (x === null || x === undefined || Number.isNaN(x)) return "–";
  return Math.round(Number(x)).toLocaleString("en-GB");
}

export function when(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  return d.toLocaleString("en-GB", { dateStyle: "medium", timeStyle: "short" });
}

export function duration(seconds) {
  if (seconds === null || seconds === undefined) return "";
  const s = Math.max(0, Math.round(seconds));
  if (s < 60) return `${s} s`;
  const m = Math.floor(s / 60);
  if (m < 60) return `${m} min ${s % 60} s`;
  return `${Math.floor(m / 60)} h ${m % 60} min`;
}

// Numbers (and number ranges) align right, words and links left.
function isText(cell) {
  if (cell instanceof Node) return cell.nodeName === "A";
  return !/^[\d\s.,:%+\-−–…()e·⁰¹²³⁴⁵⁶⁷⁸⁹⁻×]*$/.test(String(cell));
}

/** A table from column headers and rows (arrays of cells; a cell may be a Node). */
export function table(caption, headers, rows, { rowHeader = true } = {}) {
  return h(
    "div",
    { class: "table-wrap" },
    h(
      "table",
      {},
      caption ? h("caption", {}, caption) : null,
      h("thead", {}, h("tr", {}, headers.map((t, i) => h("th", { scope: "col", class: i === 0 ? "text" : "" }, t)))),
      h(
        "tbody",
        {},
        rows.map((cells) =>
          h(
            "tr",
            {},
            cells.map((c, i) =>
              i === 0 && rowHeader ? h("th", { scope: "row" }, c) : h("td", { class: isText(c) ? "text" : "" }, c),
            ),
          ),
        ),
      ),
    ),
  );
}

/** A link that downloads from the API (the session cookie authorises it). */
export function download(href, text, filename) {
  return h("a", { class: "button", href, download: filename || "" }, text);
}

/** Read a file input's first file as text. */
export function readText(file) {
  return file.text();
}
