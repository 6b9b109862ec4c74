// Studies: a baseline campaign and one-at-a-time variations of its settings (issue 13). The
// list, the form (the campaign form's fields for the baseline, a factors editor, presets, an
// optional reference campaign), a running study's progress, and a finished one's tornado,
// quantile curves and table of variants, each of which can be opened as a campaign.
import { API, del, get, getAll, post } from "../api.js";
import { plotBlock } from "../plots.js";
import { announce, download, duration, field, h, nextId, num, put, sci, showError, table, when } from "../ui.js";
import { campaignFields, campaignLabel, collect, placeErrors, sizesGiven, statusText, vehicleSummary } from "./campaigns.js";
import { ACTIVE, followJob } from "./follow.js";

const LIST_REFRESH_MS = 3000;

// Members of POST /studies that are not campaign settings, and the one setting that cannot be
// a factor (every variant measures the baseline's criteria: roadload.NOT_FACTORS).
const NOT_SETTINGS = new Set([
  "region_id",
  "region",
  "dataset_version_id",
  "vehicle_id",
  "vehicle_overrides",
  "seed",
  "name",
  "chunk_size",
  "parent_campaign_id",
  "factors",
  "reference_campaign_id",
]);
const NOT_FACTORS = new Set(["criteria"]);

// The presets of roadload.PRESETS, [setting, levels as typed in the editor];
// tests/frontend/test_studies.py holds them to the core's.
const PRESETS = [
  [
    "The paper's assumptions",
    [
      ["usage_concentration", "5,100"],
      ["s0_distribution", "lognormal"],
      ["theta_min", "0.1,0.3"],
      ["roads_per_situation", "8"],
      ["tyre_envelope_m", "0.2"],
      ["band_per_m", "0.01:5"],
    ],
  ],
  [
    "Vehicle ±10 %",
    [
      ["sprung_mass_factor", "0.9,1.1"],
      ["unsprung_mass_factor", "0.9,1.1"],
      ["suspension_stiffness_factor", "0.9,1.1"],
      ["suspension_damping_factor", "0.9,1.1"],
      ["tyre_stiffness_factor", "0.9,1.1"],
    ],
  ],
];

function label(s) {
  return s.name ? `#${s.id} ${s.name}` : `#${s.id} region ${s.region}`;
}

function plannedVariants(s) {
  const own = s.variants_simulating;
  return `${s.variants_total} (${own} simulating)`;
}

// -- list ---------------------------------------------------------------------------------------
export async function renderList(main, ctx) {
  const items = (await get("/studies", { limit: 100 })).items;
  if (items.some((s) => ACTIVE.has(s.status))) {
    const timer = setTimeout(() => {
      if (main.isConnected) renderList(main, ctx).catch(() => {});
    }, LIST_REFRESH_MS);
    ctx.onLeave(() => clearTimeout(timer));
  }
  put(
    main,
    h("h1", {}, "Studies"),
    h(
      "p",
      { class: "muted" },
      "A study runs a baseline campaign and one variant per factor level, all with the baseline's seed, and ranks the factors by their effect on the design quantile.",
    ),
    ctx.canWrite ? h("p", {}, h("a", { class: "button", href: "#/studies/new" }, "New study")) : null,
    items.length === 0
      ? h("p", { class: "muted" }, "No studies yet.")
      : table(
          null,
          ["Study", "Region (dataset)", "Factors", "Variants", "Seed", "Status", "Created"],
          items.map((s) => [
            h("a", { href: `#/studies/${s.id}` }, label(s)),
            `${s.region} v${s.dataset_version_number}`,
            s.factors.map((f) => f.name).join(", "),
            plannedVariants(s),
            String(s.seed),
            h("span", { class: `status ${s.status}` }, statusText(s)),
            when(s.created_at),
          ]),
        ),
  );
}

// -- form ---------------------------------------------------------------------------------------
/**
 * The campaign settings a factor may vary, from the API's own schema of POST /studies (built
 * from the core's settings declaration): [{name, type, choices, description}], in its order.
 */
async function factorSettings() {
  // Not under /api/v1: the OpenAPI document is served beside it, to the same origin.
  const response = await fetch("/openapi.json", { headers: { Accept: "application/json" }, credentials: "same-origin" });
  if (!response.ok) throw new Error(`the API schema could not be read (${response.status})`);
  const props = (await response.json()).components.schemas.StudyCreate.properties;
  return Object.entries(props)
    .filter(([name]) => !NOT_SETTINGS.has(name) && !NOT_FACTORS.has(name))
    .map(([name, prop]) => {
      const branch = (prop.anyOf || [prop]).find((b) => b.type !== "null") || {};
      return { name, type: branch.type, choices: branch.enum || null, description: prop.description || "" };
    });
}

function levelsHint(setting) {
  if (!setting) return "comma-separated";
  if (setting.type === "array") return "pairs LOW:HIGH, comma-separated (e.g. 0.01:5, 0.05:10)";
  if (setting.choices) return `comma-separated, of ${setting.choices.join(", ")}`;
  return "comma-separated numbers";
}

/** The levels typed for `setting` as POST /studies takes them; throws with a readable message. */
function parseLevels(setting, text) {
  const parts = text.split(",").map((p) => p.trim()).filter((p) => p !== "");
  if (parts.length === 0) throw new Error("give at least one level");
  const number = (p) => {
    const x = Number(p);
    if (p === "" || !Number.isFinite(x)) throw new Error(`${p} is not a number`);
    if (setting.type === "integer" && !Number.isInteger(x)) throw new Error(`${p} is not a whole number`);
    return x;
  };
  return parts.map((p) => {
    if (setting.type === "array") {
      const pair = p.split(":");
      if (pair.length !== 2) throw new Error(`${p} must be two numbers LOW:HIGH`);
      return pair.map((x) => number(x.trim()));
    }
    if (setting.type === "integer" || setting.type === "number") return number(p);
    return p;
  });
}

function factorsEditor(settings) {
  const byName = new Map(settings.map((s) => [s.name, s]));
  const rows = h("div", { class: "factor-rows" });
  const fieldsError = h("p", { class: "error", role: "alert" });
  const list = []; // [{row, select, levels, error}]

  const addRow = (name = "", levelsText = "") => {
    const select = h(
      "select",
      { name: "factor_name" },
      h("option", { value: "" }, "choose a setting"),
      settings.map((s) => h("option", { value: s.name }, s.name)),
    );
    select.value = name;
    const nameF = field("", select, "the setting varied");
    const levels = h("input", { name: "factor_levels", value: levelsText, placeholder: "e.g. 0.9,1.1" });
    const levelsF = field("", levels, levelsHint(byName.get(name)));
    const about = h("p", { class: "hint" }, byName.get(name)?.description || "");
    const remove = h("button", { type: "button" }, "Remove");
    const row = h("div", { class: "row factor-row" }, nameF.wrap, levelsF.wrap, remove, about);
    const entry = { row, select, levels, error: levelsF.error, nameError: nameF.error, nameF, levelsF, remove };
    select.addEventListener("change", () => {
      const s = byName.get(select.value);
      const hint = levelsF.wrap.querySelector(".hint");
      if (hint) hint.textContent = levelsHint(s);
      about.textContent = s ? s.description : "";
    });
    remove.addEventListener("click", () => {
      list.splice(list.indexOf(entry), 1);
      row.remove();
      renumber();
    });
    list.push(entry);
    rows.append(row);
    renumber();
    return entry;
  };
  // Rows are named by position ("Factor 2 levels"), so the labels follow a removal.
  const renumber = () =>
    list.forEach((e, i) => {
      e.nameF.wrap.querySelector("label").textContent = `Factor ${i + 1} setting`;
      e.levelsF.wrap.querySelector("label").textContent = `Factor ${i + 1} levels`;
      e.remove.setAttribute("aria-label", `Remove factor ${i + 1}`);
    });

  const add = h("button", { type: "button" }, "Add factor");
  add.addEventListener("click", () => addRow().select.focus());
  const presets = PRESETS.map(([title, factors]) => {
    const b = h("button", { type: "button" }, title);
    b.addEventListener("click", () => {
      // A preset adds its factors: a setting already listed keeps its row (levels replaced),
      // an empty row takes the next one.
      for (const [name, levels] of factors) {
        const have = list.find((e) => e.select.value === name) || list.find((e) => e.select.value === "");
        if (have) {
          have.select.value = name;
          have.select.dispatchEvent(new Event("change"));
          have.levels.value = levels;
        } else addRow(name, levels);
      }
      announce(`${title}: ${factors.length} factors`);
    });
    return b;
  });

  const fieldset = h(
    "fieldset",
    {},
    h("legend", {}, "Factors"),
    h("p", { class: "muted" }, "Each level of each factor is one variant: the baseline with that one setting changed."),
    h("div", { class: "actions", role: "group", "aria-label": "Presets" }, h("span", {}, "Presets: "), presets),
    rows,
    h("div", { class: "actions" }, add),
    fieldsError,
  );
  addRow();

  /** The factors of the form, or null after showing what is wrong next to the rows. */
  const collectFactors = () => {
    let ok = true;
    showError(fieldsError, null);
    const out = [];
    for (const e of list) {
      showError(e.error, null, e.levels);
      showError(e.nameError, null, e.select);
      const setting = byName.get(e.select.value);
      if (!setting) {
        showError(e.nameError, { message: "choose a setting" }, e.select);
        ok = false;
        continue;
      }
      try {
        out.push({ name: setting.name, levels: parseLevels(setting, e.levels.value) });
      } catch (err) {
        showError(e.error, err, e.levels);
        ok = false;
      }
    }
    if (list.length === 0) {
      showError(fieldsError, { message: "Add at least one factor (or a preset)." });
      ok = false;
    }
    return ok ? out : null;
  };

  /** Put an API error about a factor next to its row; returns whether it was one. */
  const placeFactorError = (err) => {
    let placed = false;
    for (const e of err.errors || []) {
      const m = String(e.loc || "").match(/^body\.factors\.(\d+)/);
      if (m && list[Number(m[1])]) {
        showError(list[Number(m[1])].error, { message: e.msg }, list[Number(m[1])].levels);
        placed = true;
      }
    }
    // The service names a factor by position ("factors[1]: …") or by setting ("factor theta_min: …").
    const byIndex = err.message.match(/^factors\[(\d+)\]/);
    const byFactor = err.message.match(/^factor (\w+)/);
    const entry = byIndex ? list[Number(byIndex[1])] : byFactor ? list.find((e) => e.select.value === byFactor[1]) : null;
    if (entry) {
      showError(entry.error, err, entry.levels);
      placed = true;
    } else if (/^factors\b/.test(err.message)) {
      showError(fieldsError, err);
      placed = true;
    }
    return placed;
  };

  return { fieldset, collectFactors, placeFactorError };
}

export async function renderForm(main, ctx) {
  if (!ctx.canWrite) {
    put(main, h("h1", {}, "New study"), h("p", {}, "Your role can view studies but not start them."));
    return;
  }
  const [regions, vehicles, finished, settings] = await Promise.all([
    getAll("/regions"),
    getAll("/vehicles"),
    getAll("/campaigns", { status: "succeeded" }),
    factorSettings(),
  ]);
  const { errors, loadVersions, inputs, campaign, advanced } = campaignFields(regions, vehicles);
  const factors = factorsEditor(settings);
  const refSel = h(
    "select",
    { name: "reference_campaign_id" },
    h("option", { value: "" }, "none"),
    finished.map((c) => h("option", { value: c.id }, `${campaignLabel(c)} (region ${c.region}, seed ${c.seed})`)),
  );
  const refF = field("Reference campaign", refSel, "optional: every variant's design life is compared with its design customer's");
  errors.reference_campaign_id = refF;

  const submitError = h("p", { class: "error", role: "alert" });
  const form = h(
    "form",
    { novalidate: true, "aria-labelledby": "study-form-title" },
    h("h1", { id: "study-form-title" }, "New study"),
    h(
      "p",
      { class: "muted" },
      "The baseline is a campaign (prefilled with the settings of Fauriat et al. 2015); every variant runs with its seed, so the differences are the factors' alone.",
    ),
    inputs,
    campaign,
    advanced,
    factors.fieldset,
    h("fieldset", {}, h("legend", {}, "Reference"), refF.wrap),
    h("div", { class: "actions" }, h("button", { class: "primary", type: "submit" }, "Start study")),
    submitError,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const f of Object.values(errors)) showError(f.error, null, f.input);
    showError(submitError, null);
    const sized = sizesGiven(form, errors);
    const chosen = factors.collectFactors();
    if (!sized || chosen === null) return showError(submitError, { message: "Check the fields marked above." });
    const body = { ...collect(form), factors: chosen };
    if (refSel.value) body.reference_campaign_id = Number(refSel.value);
    const button = form.querySelector('button[type="submit"]');
    button.disabled = true;
    try {
      const created = await post("/studies", body);
      announce(`Study ${created.id} started`);
      ctx.go(`#/studies/${created.id}`);
    } catch (err) {
      // Beside its factor only; the button's line points up to it.
      if (factors.placeFactorError(err)) showError(submitError, { message: "Check the factors marked above." });
      else placeErrors(err, errors, submitError);
    } finally {
      button.disabled = false;
    }
  });
  put(main, form);
  await loadVersions();
}

// -- detail -------------------------------------------------------------------------------------
export async function renderDetail(main, ctx, id) {
  const s = await get(`/studies/${id}`);
  const progress = h("progress", { max: "1", value: String(s.progress), "aria-label": "Study progress" });
  const statusEl = h("span", { class: `status ${s.status}` }, s.status);
  const profiles = h("span", { class: "muted" });
  const eta = h("span", { class: "muted" });
  const actionError = h("p", { class: "error", role: "alert" });
  const cancel = ctx.canWrite ? h("button", { type: "button", class: "danger" }, "Cancel study") : null;
  const results = h("div", { id: "results" });

  const show = (now) => {
    statusEl.textContent = now.status;
    statusEl.className = `status ${now.status}`;
    progress.value = now.progress;
    progress.setAttribute("aria-valuetext", `${Math.round(now.progress * 100)} %`);
    profiles.textContent = `${now.profiles_done} of ${now.profiles_total} simulated profiles`;
    eta.textContent = ACTIVE.has(now.status) && now.eta_s !== null && now.eta_s !== undefined ? `about ${duration(now.eta_s)} left` : "";
    if (cancel) cancel.hidden = !ACTIVE.has(now.status);
    if (now.error) showError(actionError, { message: `The study failed: ${now.error}` });
  };
  cancel?.addEventListener("click", async () => {
    showError(actionError, null);
    if (!confirm(`Cancel study #${id}? It stops, and its results will not be computed.`)) return;
    cancel.disabled = true;
    try {
      await post(`/studies/${id}/cancel`);
      announce("Cancellation requested");
    } catch (err) {
      showError(actionError, err);
    } finally {
      cancel.disabled = false;
    }
  });

  const factorRows = s.factors.map((f) => [f.name, f.levels.map((l) => (Array.isArray(l) ? l.join(":") : String(l))).join(", ")]);
  const settingsRows = Object.entries(s.settings).map(([k, v]) => [k, Array.isArray(v) ? v.join(", ") : String(v)]);
  put(
    main,
    h("h1", {}, `Study ${label(s)}`),
    h(
      "p",
      {},
      `Region ${s.region}, dataset v${s.dataset_version_number}; ${vehicleSummary(s)}; seed ${s.seed}; ${plannedVariants(s)} variants. `,
      s.reference_campaign_id ? h("a", { href: `#/campaigns/${s.reference_campaign_id}` }, `Reference: campaign #${s.reference_campaign_id}.`) : null,
    ),
    h(
      "section",
      { class: "panel", "aria-label": "Progress" },
      h("div", { class: "row" }, h("span", {}, "Status: ", statusEl), profiles, eta),
      progress,
      h("div", { class: "actions" }, cancel),
      actionError,
    ),
    h("details", {}, h("summary", {}, "Factors and baseline settings"), table(null, ["Factor", "Levels"], factorRows), table(null, ["Baseline setting", "Value"], settingsRows)),
    results,
  );
  show(s);

  const finish = async (now) => {
    if (!main.isConnected) return;
    if (now.status === "succeeded") await renderResults(results, ctx, now);
    if (ctx.canWrite) main.append(deleteBlock(ctx, now));
  };
  await followJob(ctx, `/studies/${id}`, "study", s, { show, finish, errorBox: actionError });
}

function deleteBlock(ctx, s) {
  const error = h("p", { class: "error", role: "alert" });
  const button = h("button", { type: "button", class: "danger" }, "Delete this study");
  button.addEventListener("click", async () => {
    if (!confirm(`Delete study #${s.id} and the results of its variants?`)) return;
    try {
      await del(`/studies/${s.id}`);
      ctx.go("#/studies");
    } catch (err) {
      showError(error, err);
    }
  });
  return h("section", {}, h("h2", {}, "Delete"), button, error);
}

// "value (low … high)" of a {value, low, high} ratio, to 4 digits.
function ratioText(r) {
  if (!r) return "–";
  return `${num(r.value)} (${num(r.low)} … ${num(r.high)})`;
}

async function renderResults(el, ctx, s) {
  const doc = await get(`/studies/${s.id}/results`);
  const stem = `study-${s.id}`;
  const variants = s.plan.variants;
  const criterion = h("select", { name: "criterion" }, doc.criteria.map((c) => h("option", { value: c }, c)));
  const critF = field("Criterion", criterion);
  const view = h("div", { "aria-live": "polite" });
  const draw = () => put(view, criterionView(ctx, s, doc, criterion.value, stem));
  criterion.addEventListener("change", draw);
  put(
    el,
    h("h2", {}, "Results"),
    h(
      "div",
      { class: "actions", role: "group", "aria-label": "Downloads" },
      download(`${API}/studies/${s.id}/results`, "Study (JSON)", `${stem}.json`),
      download(`${API}/studies/${s.id}/report.html`, "Download report (HTML, prints to PDF)", `${stem}-report.html`),
    ),
    h(
      "p",
      { class: "muted" },
      `${variants.length} variants with seed ${doc.seed}. Ratios are each variant's D(${doc.design_quantile}) over the baseline's, with their ${Math.round(doc.settings.confidence_level * 100)} % bootstrap interval (paired when the two share the population plan).`,
    ),
    h("div", { class: "row" }, critF.wrap),
    view,
  );
  draw();
}

function criterionView(ctx, s, doc, cr, stem) {
  const q = doc.design_quantile;
  const hasReference = doc.reference !== null && doc.reference !== undefined;
  const rows = [{ label: "baseline", variant: 0, simulates: true, ...doc.baseline }, ...doc.factors];
  const headers = ["Variant", "Simulations", `D(${q})`, "Ratio to baseline (interval)", "Elasticity"];
  if (hasReference) headers.push(`Life ratio to ${doc.reference.name} (interval)`);
  headers.push("Open");
  const body = rows.map((r) => {
    const cells = [
      r.label,
      r.variant === 0 ? "own" : r.simulates ? "own" : "the baseline's",
      sci(r.design_quantile_interval[cr].estimate),
      r.variant === 0 ? "1" : ratioText(r.ratio[cr]),
      r.variant === 0 ? "–" : num(r.elasticity[cr], 3),
    ];
    if (hasReference) cells.push(ratioText(r.life_ratio_to_reference && r.life_ratio_to_reference[cr]));
    cells.push(variantActions(ctx, s, r.variant));
    return cells;
  });
  return h(
    "div",
    {},
    h(
      "div",
      { class: "study-plots" },
      plotBlock(`Tornado: ${cr}`, `/studies/${s.id}/plots/tornado?criterion=${cr}`, `${stem}-tornado-${cr}`),
      plotBlock(`Quantile plot: ${cr}`, `/studies/${s.id}/plots/quantile?criterion=${cr}`, `${stem}-quantile-${cr}`),
    ),
    h(
      "section",
      { id: "variants" },
      h("h3", {}, "Variants"),
      table(`The baseline and each factor level (${cr}; factors ranked: ${doc.ranking[cr].join(", ") || "none"})`, headers, body),
      h(
        "p",
        { class: "muted" },
        "Open as campaign runs the variant again as a campaign of its own: same dataset version, vehicle, seed and settings, hence the same numbers. ",
        h("a", { href: "#/compare" }, "Compare campaigns"),
        " then sets one against another (for instance a variant against the baseline) with the fatigue-life plot.",
      ),
    ),
  );
}

function variantActions(ctx, s, index) {
  const v = s.plan.variants.find((x) => Number(x.index) === Number(index));
  const error = h("span", { class: "error", role: "alert", id: nextId("open-err") });
  const json = download(`${API}/studies/${s.id}/variants/${index}/results`, "JSON", `study-${s.id}-variant-${index}.json`);
  json.setAttribute("aria-label", `Result of ${v.label} (JSON)`);
  if (!ctx.canWrite) return h("span", { class: "actions" }, json);
  const open = h(
    "button",
    {
      type: "button",
      "aria-describedby": error.id,
      title: "Starts a campaign with this variant's settings, the study's seed, dataset version and vehicle: the same seed gives the same numbers.",
    },
    "Open as campaign",
  );
  open.setAttribute("aria-label", `Open ${v.label} as campaign`);
  open.addEventListener("click", async () => {
    showError(error, null);
    open.disabled = true;
    try {
      const body = {
        ...v.settings,
        name: `${s.name || `study ${s.id}`} ${v.label}`.slice(0, 128),
        dataset_version_id: s.dataset_version_id,
        seed: s.seed,
      };
      if (s.vehicle_id !== null) body.vehicle_id = s.vehicle_id;
      if (Object.keys(s.vehicle_overrides || {}).length) body.vehicle_overrides = s.vehicle_overrides;
      // Settings the resolution left empty mean "the default", as if left out.
      for (const [k, value] of Object.entries(body)) if (value === null) delete body[k];
      const created = await post("/campaigns", body);
      announce(`Campaign ${created.id} started`);
      ctx.go(`#/campaigns/${created.id}`);
    } catch (err) {
      showError(error, err);
      open.disabled = false;
    }
  });
  return h("span", { class: "actions" }, open, json, error);
}
