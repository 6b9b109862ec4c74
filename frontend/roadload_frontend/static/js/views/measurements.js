// Measurements: upload recordings (with upload progress), list them, and on a recording's page
// see what the server's readers found in it (channels, units, rate, duration), map its
// channels to the filter's roles, and start road estimations from it.
import { del, get, getAll, patch, post, upload } from "../api.js";
import { plotBlock } from "../plots.js";
import { announce, duration, errorText, field, h, nextId, num, put, registerLabels, sci, showError, table, when } from "../ui.js";

const ROAD_TYPES = ["city", "country", "highway", "mountain", "off_road"];
const PAYLOADS = ["0%", "50%", "100%"];

// The channel roles of docs/estimation.md: [role, label, dimension of its unit].
export const ROLES = [
  ["time", "Time", "time"],
  ["speed", "Speed", "velocity"],
  ["suspension_travel", "Suspension travel (zs − zt)", "length"],
  ["sprung_displacement", "Sprung displacement (zs)", "length"],
  ["sprung_acceleration", "Sprung acceleration", "acceleration"],
  ["unsprung_acceleration", "Unsprung acceleration", "acceleration"],
];
// A channel-map error names its role by its code ("sprung_acceleration"): shown by its label.
registerLabels(Object.fromEntries(ROLES.map(([role, label]) => [role, label])));
// Channel names looked for when a recording has no map (the server's defaults).
const DEFAULT_NAMES = {
  time: "time_s",
  speed: "speed_kmh",
  suspension_travel: "suspension_travel",
  sprung_displacement: "sprung_displacement",
  sprung_acceleration: "sprung_acceleration",
  unsprung_acceleration: "unsprung_acceleration",
};
// Units the readers know, by dimension (suggestions; the server has the last word).
const UNITS = {
  time: ["s", "ms"],
  velocity: ["m/s", "km/h", "kph"],
  length: ["m", "cm", "mm"],
  acceleration: ["m/s²", "m/s^2", "m/s2", "g"],
};

// -- CSV dialect: the server's guess (roadload.guess_csv_dialect), previewed in the form --------

// What the guess tries, in its order of preference (the server's `_DELIMITERS`).
const GUESSED_DELIMITERS = [",", ";", "\t", "|"];
// What the form offers: those and the space, which is never guessed because it also sits
// inside column names ("acc_body [m/s^2]"); a space-separated file is read once it is chosen.
const DELIMITERS = [",", ";", "\t", " ", "|"];
const DELIMITER_NAMES = { ",": "comma", ";": "semicolon", "\t": "tab", " ": "space", "|": "bar" };
const DECIMAL_NAMES = { ".": "point", ",": "comma" };

function isNumber(cell, decimal) {
  let t = cell.trim().replace(/^"|"$/g, "");
  if (decimal === ",") {
    if (t.includes(".")) return false;
    t = t.replace(",", ".");
  }
  return t !== "" && Number.isFinite(Number(t));
}

/**
 * The delimiter and decimal mark under which the header and every line have the same number
 * of fields (two or more) and the most cells read as numbers; ties go to the comma, then
 * ";", tab, "|", and to the point. The same rule the server applies when the form leaves the
 * choice to it, so what the form shows is what the upload will use.
 */
export function guessDialect(head, complete) {
  let lines = head.split(/\r\n|\n|\r/).filter((l) => l.trim() && !l.trimStart().startsWith("#"));
  if (lines.length > 2 && !complete) lines = lines.slice(0, -1);
  lines = lines.slice(0, 64);
  let best = null;
  let choice = null;
  GUESSED_DELIMITERS.forEach((delimiter, rank) => {
    if (!lines.length) return;
    const width = lines[0].split(delimiter).length;
    if (width < 2 || lines.slice(1).some((l) => l.split(delimiter).length !== width)) return;
    for (const decimal of [".", ","]) {
      if (decimal === delimiter) continue;
      let rows = lines.slice(1).map((l) => l.split(delimiter));
      if (rows.length && !rows[0].every((c) => isNumber(c, decimal))) rows = rows.slice(1);
      const numbers = rows.reduce((n, r) => n + r.filter((c) => isNumber(c, decimal)).length, 0);
      const score = [numbers, -rank, decimal === "," ? -1 : 0];
      if (!best || score[0] > best[0] || (score[0] === best[0] && (score[1] > best[1] || (score[1] === best[1] && score[2] > best[2])))) {
        best = score;
        choice = { delimiter, decimal };
      }
    }
  });
  return choice;
}

/** A cell as the server's reader takes it: the decimal mark made a point, then a number. */
function readsAsNumber(cell, decimal) {
  const t = (decimal === "." ? cell : cell.replaceAll(decimal, ".")).trim();
  return t !== "" && Number.isFinite(Number(t));
}

/**
 * The columns a CSV head splits into under `delimiter`, and whether its first lines read with
 * it and `decimal` (as many fields as the header, each a number; a row of words under the
 * header is a units row). A preview of what the server's reader will find, which has the last
 * word on the whole file.
 */
export function previewColumns(head, complete, delimiter, decimal) {
  let lines = head.split(/\r\n|\n|\r/).filter((l) => l.trim() && !l.trimStart().startsWith("#"));
  if (lines.length > 2 && !complete) lines = lines.slice(0, -1);
  if (!lines.length) return null;
  const columns = lines[0].split(delimiter).map((c) => c.trim().replace(/^"|"$/g, ""));
  let rows = lines.slice(1, 64).map((l) => l.split(delimiter));
  if (rows.length && !rows[0].every((c) => readsAsNumber(c, decimal))) rows = rows.slice(1);
  const fits = columns.length >= 2 && rows.length > 0 && rows.every((r) => r.length === columns.length && r.every((c) => readsAsNumber(c, decimal)));
  return { columns, fits };
}

function dialectText(csv) {
  const guessed = new Set(csv.guessed);
  const part = (k, shown) => `${shown}${guessed.has(k) ? " (guessed from the file)" : " (as chosen)"}`;
  return `delimiter ${part("delimiter", DELIMITER_NAMES[csv.delimiter] || JSON.stringify(csv.delimiter))}, decimal mark ${part("decimal", csv.decimal === "," ? "comma" : "point")}`;
}

function size(bytes) {
  if (bytes < 1024) return `${bytes} B`;
  if (bytes < 1024 ** 2) return `${(bytes / 1024).toFixed(1)} KiB`;
  return `${(bytes / 1024 ** 2).toFixed(1)} MiB`;
}

function rate(d) {
  return d ? `${num(d.sample_rate_hz, 4)} Hz${d.uniform ? "" : " (mean; not uniform)"}` : "–";
}

export async function renderList(main, ctx) {
  const [items, regions] = await Promise.all([getAll("/measurements"), getAll("/regions")]);
  const regionName = Object.fromEntries(regions.map((r) => [r.id, r.name]));
  put(
    main,
    h("h1", {}, "Measurements"),
    ctx.canWrite ? uploadForm(ctx, regions) : null,
    h("h2", {}, "Stored recordings"),
    h("p", {}, h("a", { href: "#/estimations" }, "All road estimations")),
    items.length === 0
      ? h("p", { class: "muted" }, "No recordings yet.")
      : table(
          null,
          ["File", "Format", "Size", "Channels", "Rate", "Duration", "Region", "Road type", "Uploaded"],
          items.map((m) => [
            h("a", { href: `#/measurements/${m.id}` }, `${m.original_filename} (#${m.id})`),
            m.format,
            size(m.size_bytes),
            m.detected ? String(m.detected.channels.length) : "–",
            rate(m.detected),
            m.detected ? duration(m.detected.duration_s) : "–",
            m.region_id ? regionName[m.region_id] || `#${m.region_id}` : "–",
            m.road_type || "–",
            when(m.created_at),
          ]),
        ),
  );
}

function uploadForm(ctx, regions) {
  const file = field("Recording", h("input", { type: "file", name: "file", accept: ".csv,.mf4,.mdf" }), ".csv, .mf4 or .mdf");
  const region = field("Region", h("select", { name: "region" }, h("option", { value: "" }, "not given"), regions.map((r) => h("option", { value: r.name }, r.name))));
  const road = field("Road type", h("select", { name: "road_type" }, h("option", { value: "" }, "not given"), ROAD_TYPES.map((t) => h("option", { value: t }, t))));
  const notes = field("Notes", h("input", { name: "notes", maxlength: 10000 }));
  // How to read a CSV file; MDF4 files carry their own time base and units.
  const choice = (names, d) => `${names[d]}${d === "\t" || d === " " ? "" : ` (${d})`}`;
  const reading = {
    delimiter: field(
      "CSV delimiter",
      h("select", { name: "delimiter" }, h("option", { value: "" }, "guess from the file"), DELIMITERS.map((d) => h("option", { value: d }, choice(DELIMITER_NAMES, d)))),
    ),
    decimal: field("Decimal mark", h("select", { name: "decimal" }, h("option", { value: "" }, "guess from the file"), Object.keys(DECIMAL_NAMES).map((d) => h("option", { value: d }, choice(DECIMAL_NAMES, d))))),
    time_channel: field("Time column", h("input", { name: "time_channel" }), "default: time, time_s, t or the first in s/ms"),
    sample_rate_hz: field("Sample rate (Hz)", h("input", { name: "sample_rate_hz", type: "number", min: "0", step: "any" }), "only for a CSV file without a time column"),
  };
  // The guess for the chosen file, shown before the upload and preselected; the columns the
  // choices give are previewed, and follow every change of them.
  const guess = h("p", { class: "hint", id: "dialect-guess", role: "status" });
  const preview = h("p", { id: "dialect-preview", role: "status" });
  const dialect = h("div", { class: "fields", hidden: true }, reading.delimiter.wrap, reading.decimal.wrap);
  let head = null; // {text, complete} of the chosen CSV file
  let guessed = null; // {delimiter, decimal} preselected from the guess
  const chosen = () => ({
    delimiter: reading.delimiter.input.value || (guessed ? guessed.delimiter : ","),
    decimal: reading.decimal.input.value || (guessed ? guessed.decimal : "."),
  });
  const showPreview = () => {
    preview.textContent = "";
    preview.className = "";
    if (!head) return;
    const { delimiter, decimal } = chosen();
    const p = previewColumns(head.text, head.complete, delimiter, decimal);
    if (!p) return;
    preview.textContent = `Columns read this way (${p.columns.length}): ${p.columns.join(", ")}.`;
    if (!p.fits) {
      preview.textContent += ` With a ${DELIMITER_NAMES[delimiter]} delimiter and a decimal ${DECIMAL_NAMES[decimal]}, the first lines are not rows of numbers under this header: choose the right ones, or the upload is refused.`;
      preview.className = "error";
    }
  };
  for (const k of ["delimiter", "decimal"]) reading[k].input.addEventListener("change", showPreview);
  file.input.addEventListener("change", async () => {
    guess.textContent = "";
    head = null;
    guessed = null;
    for (const k of ["delimiter", "decimal"]) {
      reading[k].input.value = "";
      for (const o of reading[k].input.options) o.textContent = o.textContent.replace(/ – guessed$/, "");
    }
    const f = file.input.files[0];
    dialect.hidden = !f || !/\.csv$/i.test(f.name);
    showPreview();
    if (dialect.hidden) return;
    const chunk = 64 * 1024;
    head = { text: await f.slice(0, chunk).text(), complete: f.size <= chunk };
    const g = guessDialect(head.text, head.complete);
    if (!g) {
      guess.textContent = "No delimiter fits every line: choose the delimiter and the decimal mark.";
    } else {
      guessed = g;
      for (const k of ["delimiter", "decimal"]) {
        const select = reading[k].input;
        select.value = g[k];
        select.selectedOptions[0].textContent += " – guessed";
      }
      guess.textContent = `Read as: ${DELIMITER_NAMES[g.delimiter]}-separated, decimal ${DECIMAL_NAMES[g.decimal]} (guessed; change it below).`;
    }
    showPreview();
  });
  const bar = h("progress", { max: "1", value: "0", "aria-label": "Upload progress", hidden: true });
  const error = h("p", { class: "error", role: "alert", id: "upload-error" });
  const button = h("button", { type: "submit", class: "primary" }, "Upload");
  const form = h(
    "form",
    { class: "panel", novalidate: true, "aria-labelledby": "upload-title" },
    h("h2", { id: "upload-title" }, "Upload a recording"),
    h("div", { class: "fields" }, file.wrap, region.wrap, road.wrap, notes.wrap),
    guess,
    dialect,
    preview,
    h("details", {}, h("summary", {}, "More CSV reading options"), h("div", { class: "fields" }, reading.time_channel.wrap, reading.sample_rate_hz.wrap)),
    h("div", { class: "actions" }, button, bar),
    error,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    showError(error, null);
    showError(file.error, null, file.input);
    for (const r of Object.values(reading)) showError(r.error, null, r.input);
    const f = file.input.files[0];
    if (!f) return showError(file.error, { message: "Choose a file to upload." }, file.input);
    const metadata = { notes: notes.input.value };
    // Left as guessed, the server guesses from the content by the same rule (and says so with
    // the recording); once either is changed, both are sent as shown, so that what the form
    // shows is what is read.
    const picked = { delimiter: reading.delimiter.input.value, decimal: reading.decimal.input.value };
    const changed = Object.entries(picked).some(([k, v]) => v && (!guessed || v !== guessed[k]));
    if (changed) {
      for (const [k, v] of Object.entries(picked)) if (v) metadata[k] = v;
    }
    if (reading.time_channel.input.value.trim()) metadata.time_channel = reading.time_channel.input.value.trim();
    if (reading.sample_rate_hz.input.value) metadata.sample_rate_hz = Number(reading.sample_rate_hz.input.value);
    if (region.input.value) metadata.region = region.input.value;
    if (road.input.value) metadata.road_type = road.input.value;
    const data = new FormData();
    data.append("file", f);
    data.append("metadata", JSON.stringify(metadata));
    bar.hidden = false;
    bar.value = 0;
    button.disabled = true;
    try {
      const made = await upload("/measurements", data, (p) => {
        bar.value = p;
      });
      announce(`Uploaded ${made.original_filename}`);
      ctx.go(`#/measurements/${made.id}`);
    } catch (err) {
      // The API's reason next to what it is about: a reading option it names, else the file
      // (unknown extension, unreadable, …).
      const named = Object.keys(reading).find((k) => err.message.includes(k) || (err.errors || []).some((x) => String(x.loc).endsWith(k)));
      if (named) {
        const r = reading[named];
        // The time column and the sample rate sit under the collapsed options.
        const details = r.wrap.closest("details");
        if (details) details.open = true;
        showError(r.error, err, r.input);
        r.input.focus();
      } else showError(file.error, err, file.input);
      // Shown once, beside its field; this line points up to it.
      showError(error, { message: "Upload refused: see the field marked above." });
      bar.hidden = true;
    } finally {
      button.disabled = false;
    }
  });
  return form;
}

export async function renderDetail(main, ctx, id) {
  const [m, regions, estimations, others] = await Promise.all([
    get(`/measurements/${id}`),
    getAll("/regions"),
    getAll("/estimations", { measurement_id: id }),
    getAll("/measurements"),
  ]);
  const regionName = Object.fromEntries(regions.map((r) => [r.id, r.name]));
  const error = h("p", { class: "error", role: "alert" });
  const d = m.detected;
  const rows = [
    ["File name", m.original_filename],
    ["Format", m.format],
    ["Size", `${size(m.size_bytes)} (${m.size_bytes} bytes)`],
    ["SHA-256", m.sha256],
    ["Region", m.region_id === null ? "–" : regionName[m.region_id] || `#${m.region_id}`],
    ["Road type", m.road_type || "–"],
    ["Notes", m.notes || "–"],
    ["Uploaded", `${when(m.created_at)} by ${m.owner_name}`],
  ];
  if (d) {
    rows.push(
      ["Samples", String(d.n_samples)],
      ["Sample rate", rate(d)],
      ["Duration", `${num(d.duration_s, 5)} s (${duration(d.duration_s)})`],
      ["Time base", d.time_channel ? `channel ${d.time_channel}` : "from the sample rate"],
    );
    if (d.csv) rows.push(["CSV reading", dialectText(d.csv)]);
  }
  const mine = ctx.canWrite && (ctx.isAdmin || ctx.me.id === m.owner_id);
  const remove = h("button", { type: "button", class: "danger" }, "Delete recording");
  remove.addEventListener("click", async () => {
    if (!confirm(`Delete ${m.original_filename}?`)) return;
    try {
      await del(`/measurements/${m.id}`);
      ctx.go("#/measurements");
    } catch (err) {
      showError(error, err);
    }
  });
  put(
    main,
    h("h1", {}, `Measurement #${m.id}: ${m.original_filename}`),
    table(null, ["Property", "Value"], rows),
    d
      ? h(
          "section",
          { "aria-labelledby": "channels-title" },
          h("h2", { id: "channels-title" }, "Detected channels"),
          table(
            null,
            ["Channel", "Unit in the file", "SI unit", "Quantity"],
            d.channels.map((c) => [c.name, c.original_unit || "(none)", c.unit || "(none)", c.dimension || "unknown"]),
          ),
        )
      : h("p", { class: "muted" }, "This recording was stored before uploads were parsed: no channels known."),
    d ? plotBlock("Raw channels (file units, before mapping)", `/measurements/${m.id}/plots/raw`, `measurement-${m.id}-raw`) : null,
    d ? (mine ? mappingForm(ctx, m) : mappingTable(m)) : null,
    d && mine ? reuseForm(ctx, m, others.filter((o) => o.id !== m.id && o.channel_map)) : null,
    estimationsBlock(ctx, m, estimations),
    h("p", {}, h("a", { href: "#/measurements" }, "All measurements")),
    mine ? remove : null,
    error,
  );
}

// -- channel map ----------------------------------------------------------------------------

/** A stored map entry as {channel, unit, invert}. */
function spec(value) {
  if (!value) return { channel: "", unit: "", invert: false };
  if (typeof value === "string") return { channel: value, unit: "", invert: false };
  return { channel: value.channel || "", unit: value.unit || "", invert: Boolean(value.invert) };
}

/**
 * What the map holds for each role: the stored map; else the map the server proposes from
 * the channel names and units; else the default names the file has. Time is the file's time
 * base whenever nothing says otherwise.
 */
function initialMap(m) {
  const names = new Set(m.detected.channels.map((c) => c.name));
  if (m.detected.time_channel) names.add(m.detected.time_channel);
  const proposed = m.proposed_channel_map;
  const out = {};
  for (const [role] of ROLES) {
    if (m.channel_map) out[role] = spec(m.channel_map[role]);
    else if (proposed && role !== "time") out[role] = spec(proposed[role]);
    else if (role === "time" && m.detected.time_channel) out[role] = spec(m.detected.time_channel);
    else out[role] = spec(names.has(DEFAULT_NAMES[role]) ? DEFAULT_NAMES[role] : "");
  }
  return out;
}

/** Where the form's preselection came from, in a sentence. */
function mapOrigin(m) {
  if (m.channel_map) return "As saved for this recording.";
  if (m.proposed_channel_map) return "Proposed from the channel names and units (nothing saved yet): check it, then save.";
  return "Nothing saved and nothing to propose: the default channel names are preselected where the file has them.";
}

function mappingTable(m) {
  const map = initialMap(m);
  return h(
    "section",
    { "aria-labelledby": "map-title" },
    h("h2", { id: "map-title" }, "Channel map"),
    h("p", { class: "muted" }, m.channel_map ? "As saved for this recording." : "None saved: the default channel names are used."),
    table(
      null,
      ["Role", "File channel", "Unit", "Inverted"],
      ROLES.map(([role, label]) => [label, map[role].channel || "not used", map[role].unit || "as in the file", map[role].invert ? "yes" : "no"]),
    ),
  );
}

/** Which of a role's inputs a channel-map error is about: the unit, or the channel. */
export function errorTarget(message) {
  const m = /role '([a-z_]+)'/.exec(message);
  if (!m) return null;
  // "channel map: role 'x' needs a …, unit 'mm' is a …" and "role 'x': unknown unit …" are
  // about the unit typed; "channel 'c' (unit 'mm') is a length; role 'x' needs …" and
  // "missing channel …" are about the channel chosen.
  const aboutUnit = /^channel map: role '[a-z_]+'/.test(message) && /unit/.test(message);
  return { role: m[1], part: aboutUnit ? "unit" : "channel" };
}

/** "Reuse the map of recording #n": the server copies it, checked against this file. */
function reuseForm(ctx, m, sources) {
  if (!sources.length) return null;
  const pick = field(
    "Reuse the map of",
    h("select", { name: "channel-map-from" }, sources.map((o) => h("option", { value: String(o.id) }, `recording #${o.id} (${o.original_filename})`))),
    "copied and checked against this file's channels",
  );
  const button = h("button", { type: "submit" }, "Reuse map");
  const form = h("form", { class: "row", novalidate: true, "aria-label": "Reuse another recording's channel map" }, pick.wrap, button);
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    showError(pick.error, null, pick.input);
    button.disabled = true;
    try {
      await patch(`/measurements/${m.id}`, { channel_map_from: Number(pick.input.value) });
      announce(`Channel map of recording #${pick.input.value} reused`);
      await renderDetail(document.getElementById("main"), ctx, m.id);
    } catch (err) {
      showError(pick.error, err, pick.input);
      button.disabled = false;
    }
  });
  return form;
}

function mappingForm(ctx, m) {
  const map = initialMap(m);
  const channels = m.detected.channels.map((c) => c.name);
  const timeNames = m.detected.time_channel ? [m.detected.time_channel] : [];
  const inputs = {}; // role → {channel, unit, invert, error}
  const rows = ROLES.map(([role, label, dim]) => {
    const errorId = nextId("map-err");
    const error = h("p", { class: "error", role: "alert", id: errorId });
    const names = role === "time" ? timeNames : channels;
    const channel = h(
      "select",
      { name: `channel-${role}`, "aria-label": `File channel for ${label}`, "aria-describedby": errorId },
      h("option", { value: "" }, "not used"),
      names.map((n) => h("option", { value: n }, n)),
    );
    channel.value = names.includes(map[role].channel) ? map[role].channel : "";
    const listId = nextId("units");
    const unit = h("input", {
      name: `unit-${role}`,
      value: map[role].unit,
      list: listId,
      size: 9,
      placeholder: "as in file",
      "aria-label": `Unit for ${label}`,
      "aria-describedby": errorId,
    });
    const invert = h("input", { type: "checkbox", name: `invert-${role}`, "aria-label": `Invert ${label}` });
    invert.checked = map[role].invert;
    inputs[role] = { channel, unit, invert, error };
    return h(
      "tr",
      {},
      h("th", { scope: "row" }, label, h("span", { class: "hint" }, ` (${dim})`)),
      h("td", { class: "text" }, channel, error),
      h("td", { class: "text" }, unit, h("datalist", { id: listId }, UNITS[dim].map((u) => h("option", { value: u })))),
      h("td", { class: "text" }, invert),
    );
  });
  const status = h("p", { class: "ok", role: "status" });
  const formError = h("p", { class: "error", role: "alert", id: "map-error" });
  const save = h("button", { type: "submit", class: "primary" }, "Save channel map");
  const form = h(
    "form",
    { class: "panel", novalidate: true, "aria-labelledby": "map-title" },
    h("h2", { id: "map-title" }, "Channel map"),
    h(
      "p",
      { class: "hint" },
      "Which file channel feeds each role of the filter. A unit given here replaces the file's own for that channel; invert flips its sign (suspension travel is extension positive).",
    ),
    h("p", { id: "map-origin" }, mapOrigin(m)),
    h(
      "div",
      { class: "table-wrap" },
      h(
        "table",
        { id: "map-table" },
        h("caption", {}, "Role → file channel"),
        h("thead", {}, h("tr", {}, ["Role", "File channel", "Unit", "Invert"].map((t) => h("th", { scope: "col", class: "text" }, t)))),
        h("tbody", {}, rows),
      ),
    ),
    h("div", { class: "actions" }, save),
    status,
    formError,
  );
  const clear = () => {
    status.textContent = "";
    showError(formError, null);
    for (const i of Object.values(inputs)) {
      showError(i.error, null, i.channel);
      i.unit.setAttribute("aria-invalid", "false");
    }
  };
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    clear();
    const body = {};
    for (const [role] of ROLES) {
      const i = inputs[role];
      if (!i.channel.value) continue;
      const unit = i.unit.value.trim();
      body[role] = unit || i.invert.checked ? { channel: i.channel.value, ...(unit ? { unit } : {}), invert: i.invert.checked } : i.channel.value;
    }
    save.disabled = true;
    try {
      const saved = await patch(`/measurements/${m.id}`, { channel_map: body });
      m.channel_map = saved.channel_map;
      status.textContent = "Channel map saved.";
      announce("Channel map saved");
    } catch (err) {
      // Next to the role's field the API names; the whole text under the button as well.
      const target = errorTarget(err.message);
      if (target && inputs[target.role]) {
        const i = inputs[target.role];
        showError(i.error, err, target.part === "unit" ? i.unit : i.channel);
        (target.part === "unit" ? i.unit : i.channel).focus();
        showError(formError, { message: "Not saved: see the field marked above." });
      } else showError(formError, { message: `Not saved: ${errorText(err)}` });
    } finally {
      save.disabled = false;
    }
  });
  return form;
}

// -- estimations of this recording ------------------------------------------------------------

export function estimationRows(items) {
  return items.map((e) => [
    h("a", { href: `#/estimations/${e.id}` }, `Estimation #${e.id}`),
    e.status,
    e.payload,
    e.s0_m3 === null ? "–" : sci(e.s0_m3, 3),
    e.iso_class || "–",
    e.accepted ? "yes" : "no",
    when(e.created_at),
  ]);
}
export const ESTIMATION_HEADERS = ["Estimation", "Status", "Payload", "S0 (m³)", "ISO class", "Accepted", "Created"];

function estimationsBlock(ctx, m, items) {
  return h(
    "section",
    { "aria-labelledby": "est-title" },
    h("h2", { id: "est-title" }, "Road estimations"),
    items.length === 0 ? h("p", { class: "muted" }, "None yet.") : table(null, ESTIMATION_HEADERS, estimationRows(items)),
    ctx.canWrite && m.detected ? estimationForm(ctx, m) : null,
  );
}

function estimationForm(ctx, m) {
  const vehicle = field("Vehicle", h("select", { name: "vehicle" }, h("option", { value: "" }, "roadload default")), "the nominal vehicle of the filter");
  const payload = field("Payload", h("select", { name: "payload" }, PAYLOADS.map((p) => h("option", { value: p }, p))), "during the recording");
  const smootherBox = h("input", { type: "checkbox", name: "smoother", id: nextId("smoother") });
  const smoother = h("div", { class: "field check" }, h("label", { for: smootherBox.id }, smootherBox, " RTS smoother after the filter"));
  const calibrateBox = h("input", { type: "checkbox", name: "calibrate", id: nextId("calibrate") });
  const calibrateHint = h("span", { class: "hint", id: `${calibrateBox.id}-hint` }, "Fits ks/ms and cs/ms to the recorded travel and body acceleration and filters with that car; a recording too short or noisy for it fails with the reason.");
  calibrateBox.setAttribute("aria-describedby", calibrateHint.id);
  const calibrate = h("div", { class: "field check" }, h("label", { for: calibrateBox.id }, calibrateBox, " Calibrate the vehicle from the recording"), calibrateHint);
  const error = h("p", { class: "error", role: "alert", id: "estimate-error" });
  const button = h("button", { type: "submit", class: "primary" }, "Start estimation");
  const form = h(
    "form",
    { class: "panel", novalidate: true, "aria-labelledby": "estimate-title" },
    h("h3", { id: "estimate-title" }, "Estimate the road"),
    h("div", { class: "fields" }, vehicle.wrap, payload.wrap, smoother, calibrate),
    h("div", { class: "actions" }, button),
    error,
  );
  getAll("/vehicles")
    .then((vs) => vehicle.input.append(...vs.map((v) => h("option", { value: String(v.id) }, `${v.name} (#${v.id})`))))
    .catch((err) => showError(vehicle.error, err, vehicle.input));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    showError(error, null);
    showError(vehicle.error, null, vehicle.input);
    const body = { measurement_id: m.id, payload: payload.input.value, smoother: smootherBox.checked, calibrate: calibrateBox.checked };
    if (vehicle.input.value) body.vehicle_id = Number(vehicle.input.value);
    button.disabled = true;
    try {
      const made = await post("/estimations", body);
      announce(`Estimation ${made.id} started`);
      ctx.go(`#/estimations/${made.id}`);
    } catch (err) {
      if (/vehicle/i.test(err.message)) showError(vehicle.error, err, vehicle.input);
      showError(error, err);
      button.disabled = false;
    }
  });
  return form;
}
