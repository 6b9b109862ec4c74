// Regions: the paper's Tables 2–4 of a dataset version, admin editing into a new version,
// version history with diffs, import and export.
import { API, get, getAll, request } from "../api.js";
import { announce, download, field, h, num, put, showError, table, when } from "../ui.js";
import { confirmed } from "./estimations.js";

const ROAD_TYPES = ["city", "country", "highway", "mountain", "off_road"];
const PAYLOADS = ["0%", "50%", "100%"];
// Road-model columns: [key, heading, scale to display]. S0 is shown in 10⁻⁶ m³ as the paper does.
const ROAD_COLUMNS = [
  ["S0_mean", "S0 mean (10⁻⁶ m³)", 1e6],
  ["S0_std", "S0 std (10⁻⁶ m³)", 1e6],
  ["theta_mean", "θ mean (–)", 1],
  ["theta_std", "θ std (–)", 1],
  ["speed_mean", "Speed mean (km/h)", 1],
  ["speed_std", "Speed std (km/h)", 1],
];
const USAGE_TOLERANCE = 0.1; // percent points, as the API checks

export async function renderList(main) {
  const regions = await getAll("/regions");
  put(
    main,
    h("h1", {}, "Regions"),
    table(
      null,
      ["Region", "Description", "Latest version", "Created"],
      regions.map((r) => [h("a", { href: `#/regions/${r.id}` }, r.name), r.description, `v${r.latest_version}`, when(r.created_at)]),
    ),
  );
}

// Numbers as typed: up to 12 significant digits, so 114.38 × 10⁻⁶ does not turn into
// 0.00011438000000000001 and show up in the diff as a change nobody made.
function fromDisplay(value, scale) {
  return Number((Number(value) / scale).toPrecision(12));
}
function toDisplay(value, scale) {
  return String(Number((value * scale).toPrecision(10)));
}
// Shown in the tables: the 4 significant digits the paper's tables give (a drive's S0 is not
// known better); the editor still starts from toDisplay's full value.
const SHOWN_DIGITS = 4;
function rounded(value, scale) {
  return num(value * scale, SHOWN_DIGITS);
}

// A diff's field path in the tables' words and units: [label, scale] or null (shown as is).
const ROAD_LABEL = Object.fromEntries(ROAD_COLUMNS.map(([k, t, s]) => [k, [t, s]]));
export function diffField(path) {
  const [group, a, b] = path.split(".");
  if (group === "road_types" && ROAD_LABEL[b]) return [`${a}: ${ROAD_LABEL[b][0]}`, ROAD_LABEL[b][1]];
  if (group === "usage_percent" && b !== undefined) return [`Usage ${a}, payload ${b} (%)`, 1];
  return null;
}
function diffValue(value, scale) {
  return typeof value === "number" ? rounded(value, scale) : JSON.stringify(value);
}

export async function renderRegion(main, ctx, id, opts = {}) {
  const region = await get(`/regions/${id}`);
  const versions = await getAll(`/regions/${id}/versions`);
  const accepted = ctx.isAdmin ? (await getAll("/estimations", { accepted: true })).filter((e) => e.region_id === region.id) : [];
  const versionSel = h("select", {}, versions.map((v) => h("option", { value: v.number }, `v${v.number} (${when(v.created_at)})`)));
  const body = h("div");
  const showVersion = async () => {
    const v = await get(`/regions/${id}/versions/${versionSel.value}`);
    put(body, versionView(ctx, region, v, versions));
  };
  versionSel.addEventListener("change", showVersion);
  put(
    main,
    h("h1", {}, `Region ${region.name}`),
    region.description ? h("p", {}, region.description) : null,
    h("div", { class: "row" }, field("Dataset version", versionSel).wrap),
    body,
    historyBlock(id, versions, opts.showDiff),
    ctx.isAdmin ? fromEstimationsBlock(ctx, region, accepted, opts.made) : null,
    ctx.isAdmin ? importBlock(ctx, region) : null,
  );
  await showVersion();
}

function versionView(ctx, region, v, versions) {
  const ds = v.dataset;
  const inputs = []; // {input, path: [..], scale, original}
  const editing = { on: false };
  const cell = (value, path, scale, labelText) => {
    const shown = toDisplay(value, scale);
    const text = rounded(value, scale);
    const td = h("td", { title: shown }, text);
    inputs.push({ td, path, scale, original: shown, text, labelText });
    return td;
  };
  const roadTable = h(
    "div",
    { class: "table-wrap" },
    h(
      "table",
      { id: "road-table" },
      h("caption", {}, "Road model per road type (Tables 2 and 3)"),
      h("thead", {}, h("tr", {}, h("th", { scope: "col", class: "text" }, "Road type"), ROAD_COLUMNS.map(([, t]) => h("th", { scope: "col" }, t)))),
      h(
        "tbody",
        {},
        ROAD_TYPES.map((rt) =>
          h("tr", {}, h("th", { scope: "row" }, rt), ROAD_COLUMNS.map(([k, t, s]) => cell(ds.road_types[rt][k], ["road_types", rt, k], s, `${rt} ${t}`))),
        ),
      ),
    ),
  );
  const rowTotals = {};
  const colTotals = Object.fromEntries(PAYLOADS.map((p) => [p, h("td", {})]));
  const grand = h("td", { id: "usage-total" });
  const usageTable = h(
    "div",
    { class: "table-wrap" },
    h(
      "table",
      { id: "usage-table" },
      h("caption", {}, "Usage: share of the total mileage per life situation, % (Table 4)"),
      h("thead", {}, h("tr", {}, h("th", { scope: "col", class: "text" }, "Road type"), PAYLOADS.map((p) => h("th", { scope: "col" }, `payload ${p}`)), h("th", { scope: "col" }, "Total"))),
      h(
        "tbody",
        {},
        ROAD_TYPES.map((rt) => {
          rowTotals[rt] = h("td", {});
          return h("tr", {}, h("th", { scope: "row" }, rt), PAYLOADS.map((p) => cell(ds.usage_percent[rt][p], ["usage_percent", rt, p], 1, `usage ${rt} payload ${p} (%)`)), rowTotals[rt]);
        }),
        h("tr", {}, h("th", { scope: "row" }, "All"), PAYLOADS.map((p) => colTotals[p]), grand),
      ),
    ),
  );
  const totalError = h("p", { class: "error", role: "alert", id: "usage-error" });
  const current = (item) => (editing.on ? item.input.value : item.original);
  const updateTotals = () => {
    let all = 0;
    let bad = false;
    const cols = Object.fromEntries(PAYLOADS.map((p) => [p, 0]));
    for (const rt of ROAD_TYPES) {
      let sum = 0;
      for (const item of inputs.filter((i) => i.path[0] === "usage_percent" && i.path[1] === rt)) {
        const value = Number(current(item));
        if (current(item) === "" || !Number.isFinite(value) || value < 0) bad = true;
        sum += value;
        cols[item.path[2]] += value;
      }
      rowTotals[rt].textContent = num(sum, 4);
      all += sum;
    }
    for (const p of PAYLOADS) colTotals[p].textContent = num(cols[p], 4);
    grand.textContent = `${num(all, 5)} %`;
    const off = Math.abs(all - 100) > USAGE_TOLERANCE;
    grand.className = off || bad ? "total-bad" : "";
    if (bad) return "Every usage share must be a number ≥ 0.";
    if (off) return `Usage totals ${num(all, 5)} %; it must be 100 % (within ${USAGE_TOLERANCE}).`;
    return "";
  };
  updateTotals();

  const meta = h(
    "p",
    { class: "muted" },
    `v${v.number}: ${v.reason}. Source: ${v.source || "–"}. Surveyed customers: ${v.surveyed_customers}. Created ${when(v.created_at)}.`,
  );
  const exports = h(
    "div",
    { class: "actions", role: "group", "aria-label": "Export" },
    download(`${API}/regions/${region.id}/versions/${v.number}/export?format=json`, "Export JSON", `region-${region.name}-v${v.number}.json`),
    download(`${API}/regions/${region.id}/versions/${v.number}/export?format=csv`, "Export CSV", `region-${region.name}-v${v.number}.csv`),
    v.survey_sha256 ? download(`${API}/regions/${region.id}/versions/${v.number}/survey`, "Survey rows (CSV)", `survey-${region.name}-v${v.number}.csv`) : null,
  );
  const out = h("section", {}, meta, exports, roadTable, usageTable, totalError);
  if (!ctx.isAdmin) return out;

  // -- admin: edit in place, then save as the next version ---------------------------------
  const latest = versions[0] && versions[0].number === v.number;
  const edit = h("button", { type: "button" }, "Edit tables");
  const reason = field("Reason for the change", h("textarea", { name: "reason", rows: 2, required: true }), "required; recorded with the version");
  const source = field("Source", h("input", { name: "source", value: v.source }), "where the numbers come from");
  reason.input.addEventListener("input", () => showError(reason.error, null, reason.input));
  const save = h("button", { type: "button", class: "primary" }, "Save as new version");
  const cancel = h("button", { type: "button" }, "Discard changes");
  const saveError = h("p", { class: "error", role: "alert" });
  const editForm = h("div", { class: "panel", hidden: true }, reason.wrap, source.wrap, h("div", { class: "actions" }, save, cancel), saveError);
  const validate = () => {
    const problem = updateTotals();
    showError(totalError, problem ? { message: problem } : null);
    let badCell = false;
    for (const item of inputs) {
      const ok = item.input.value.trim() !== "" && Number.isFinite(Number(item.input.value));
      item.input.setAttribute("aria-invalid", ok ? "false" : "true");
      if (!ok) badCell = true;
    }
    save.disabled = Boolean(problem) || badCell;
    return !save.disabled;
  };
  edit.addEventListener("click", () => {
    editing.on = true;
    for (const item of inputs) {
      item.input = h("input", { type: "number", step: "any", value: item.original, "aria-label": item.labelText });
      item.input.addEventListener("input", validate);
      put(item.td, item.input);
    }
    edit.hidden = true;
    editForm.hidden = false;
    validate();
    inputs[0].input.focus();
  });
  cancel.addEventListener("click", () => {
    editing.on = false;
    for (const item of inputs) put(item.td, item.text);
    edit.hidden = false;
    editForm.hidden = true;
    showError(totalError, null);
    updateTotals();
  });
  save.addEventListener("click", async () => {
    showError(saveError, null);
    showError(reason.error, null, reason.input);
    if (!validate()) return;
    if (!reason.input.value.trim()) {
      showError(reason.error, { message: "Say why the data changed." }, reason.input);
      reason.input.focus();
      return;
    }
    // Start from the version as stored and change only the cells that were edited.
    const dataset = structuredClone(ds);
    for (const item of inputs) {
      if (item.input.value.trim() === item.original) continue;
      const [a, b, c] = item.path;
      dataset[a][b][c] = fromDisplay(item.input.value, item.scale);
    }
    save.disabled = true;
    try {
      const made = await request("POST", `/regions/${region.id}/versions`, {
        json: { reason: reason.input.value.trim(), source: source.input.value.trim(), dataset },
      });
      announce(`Saved version ${made.number}`);
      await renderRegion(document.getElementById("main"), ctx, region.id);
      document.getElementById("history").scrollIntoView();
    } catch (err) {
      showError(saveError, err);
      save.disabled = false;
    }
  });
  out.append(
    latest
      ? h("div", {}, h("div", { class: "actions" }, edit), editForm)
      : h("p", { class: "muted" }, "Editing starts from the latest version."),
  );
  return out;
}

function historyBlock(regionId, versions, showNow = false) {
  const rows = versions.map((v) => [`v${v.number}`, when(v.created_at), v.author_id === null ? "seed" : v.author_name, v.reason]);
  const opts = () => versions.map((v) => h("option", { value: v.number }, `v${v.number}`));
  const a = h("select", {}, opts());
  const b = h("select", {}, opts());
  if (versions.length > 1) {
    a.value = String(versions[1].number);
    b.value = String(versions[0].number);
  }
  const out = h("div", { id: "diff", "aria-live": "polite" });
  const error = h("p", { class: "error", role: "alert" });
  const show = h("button", { type: "button" }, "Show differences");
  show.addEventListener("click", async () => {
    showError(error, null);
    try {
      const d = await get(`/regions/${regionId}/versions/${a.value}/diff/${b.value}`);
      put(
        out,
        d.changes.length === 0
          ? h("p", {}, `v${d.from_number} and v${d.to_number} hold the same data.`)
          : table(
              `From v${d.from_number} to v${d.to_number}`,
              ["Field", "Old", "New"],
              d.changes.map((c) => {
                const [label, scale] = diffField(c.field) || [c.field, 1];
                return [label, diffValue(c.old, scale), diffValue(c.new, scale)];
              }),
            ),
      );
    } catch (err) {
      showError(error, err);
    }
  });
  if (showNow && versions.length > 1) show.click();
  return h(
    "section",
    { id: "history" },
    h("h2", {}, "Version history"),
    table(null, ["Version", "Created", "Author", "Reason"], rows),
    h("div", { class: "row" }, field("From", a).wrap, field("To", b).wrap, show),
    error,
    out,
  );
}

// The loop of the paper's Tables 2 and 3: accepted road estimations become the next version's
// S0, θ and speed of their road types (the server computes it; the ids are its source).
function fromEstimationsBlock(ctx, region, accepted, made) {
  const reason = field("Reason for the new version", h("textarea", { name: "from-estimations-reason", rows: 2, required: true }), "required; recorded with the version");
  const error = h("p", { class: "error", role: "alert", id: "from-estimations-error" });
  const status = h("p", { class: "ok", role: "status", id: "from-estimations-status" }, made ? `Created v${made.number} from accepted estimations (its source names them).` : "");
  const evidence = made && made.evidence ? evidenceNote(made.evidence) : null;
  const button = h("button", { type: "submit", class: "primary" }, "New version from accepted estimations");
  const byType = {};
  for (const e of accepted) (byType[e.road_type] ||= []).push(e);
  const form = h(
    "form",
    { class: "panel", "aria-labelledby": "from-est-title", novalidate: true },
    h("h2", { id: "from-est-title" }, "New version from accepted estimations"),
    accepted.length === 0
      ? h("p", { class: "muted" }, "No accepted estimation for this region yet.")
      : table(
          "Accepted estimations of this region",
          ["Road type", "Estimations", "S0 (10⁻⁶ m³)"],
          Object.entries(byType).map(([rt, es]) => [
            rt,
            h("span", {}, es.map((e, i) => [i ? ", " : "", h("a", { href: `#/estimations/${e.id}` }, `#${e.id}`)])),
            es.map((e) => num(e.s0_m3 * 1e6, 4)).join(", "),
          ]),
        ),
    h("p", { class: "hint" }, "Road types with accepted estimations get their S0, θ and speed means from them. One upload is one drive (accepting another estimation of it replaces the earlier one), and a standard deviation needs enough drives (5 unless the server's ROADLOAD_EVIDENCE_MIN_DRIVES_FOR_STD says otherwise): with fewer, the road type keeps the latest version's stds. The other road types, the usage table and the survey are carried over from the latest version."),
    reason.wrap,
    button,
    status,
    evidence,
    error,
  );
  reason.input.addEventListener("input", () => showError(reason.error, null, reason.input));
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    showError(error, null);
    showError(reason.error, null, reason.input);
    if (!reason.input.value.trim()) {
      showError(reason.error, { message: "Say why the data changed." }, reason.input);
      reason.input.focus();
      return;
    }
    button.disabled = true;
    try {
      const json = { reason: reason.input.value.trim() };
      const made = await confirmed((extra) => request("POST", `/regions/${region.id}/versions/from-estimations`, { json: { ...json, ...extra } }));
      announce(`Saved version ${made.number} from accepted estimations`);
      await renderRegion(document.getElementById("main"), ctx, region.id, { showDiff: true, made });
      document.getElementById("history").scrollIntoView();
    } catch (err) {
      showError(error, err);
      button.disabled = false;
    }
  });
  return form;
}

// What the new version kept from the previous one, and why (the server's evidence report).
function evidenceNote(ev) {
  const items = ev.kept.map((k) => h("li", {}, `${k.road_type}: ${k.statistics.join(", ")} kept from v${k.from_version} (${k.reason})`));
  if (ev.ignored_estimation_ids.length) {
    items.push(h("li", {}, `Estimations ${ev.ignored_estimation_ids.map((i) => `#${i}`).join(", ")} not used: a newer estimation of the same recording was.`));
  }
  return h(
    "div",
    { id: "from-estimations-evidence", role: "note" },
    items.length
      ? [h("p", {}, "Kept their previous values:"), h("ul", {}, items)]
      : h("p", {}, `Every updated road type has at least ${ev.min_drives_for_std} drives: its means and stds come from them.`),
  );
}

function importBlock(ctx, region) {
  const file = field("Export file", h("input", { type: "file", accept: ".json,.csv,application/json,text/csv" }), "a JSON or CSV export");
  const reason = field("Reason", h("input", { name: "import-reason" }), "required");
  const error = h("p", { class: "error", role: "alert" });
  const button = h("button", { type: "submit", class: "primary" }, "Import as new version");
  const form = h("form", { class: "panel", "aria-labelledby": "import-title", novalidate: true }, h("h2", { id: "import-title" }, "Import a version"), h("div", { class: "row" }, file.wrap, reason.wrap), button, error);
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    showError(error, null);
    showError(file.error, null, file.input);
    showError(reason.error, null, reason.input);
    const f = file.input.files[0];
    if (!f) return showError(file.error, { message: "Choose a file." }, file.input);
    if (!reason.input.value.trim()) return showError(reason.error, { message: "Say why the data changed." }, reason.input);
    const csv = f.name.toLowerCase().endsWith(".csv");
    try {
      const made = await request("POST", `/regions/${region.id}/versions/import`, {
        body: await f.text(),
        headers: { "Content-Type": csv ? "text/csv" : "application/json" },
        query: { reason: reason.input.value.trim(), format: csv ? "csv" : "json" },
      });
      announce(`Imported version ${made.number}`);
      await renderRegion(document.getElementById("main"), ctx, region.id);
    } catch (err) {
      showError(error, err);
    }
  });
  return form;
}
