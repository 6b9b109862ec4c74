// Campaigns: the list, the form (every METHOD.md setting, the paper's values prefilled), a
// running campaign's live progress (SSE), and a finished one's results.
import { API, del, get, getAll, post, watchCampaign } from "../api.js";
import { campaignColour, plotBlock, swatch } from "../plots.js";
import { announce, download, duration, errorField, field, h, km, num, percent, plainWords, put, registerLabels, sci, showError, table, when } from "../ui.js";
import { damageDefinition, helpLink } from "./help.js";

export const CRITERIA = [
  ["sprung_acceleration", "body (sprung) acceleration"],
  ["unsprung_acceleration", "wheel (unsprung) acceleration"],
  ["suspension_travel", "suspension travel"],
  ["tyre_force", "tyre force"],
  ["suspension_force", "suspension force"],
];
const ACTIVE = new Set(["queued", "running"]);

// [name, label, hint, paper default, kind]; kind "int" | "float". METHOD.md's table.
const MAIN_SETTINGS = [
  ["simulations_per_situation", "Simulated customers N", "required; each drives all 15 life situations", 50, "int"],
  ["profile_length_km", "Profile length L (km)", "required; per simulated road", 20, "float"],
  ["virtual_customers", "Virtual customers M", "blank: the region's survey size", "", "int"],
  ["mileage_km", "Target mileage (km)", "life of the design customer", 200000, "float"],
  ["design_quantile", "Design quantile q*", "population quantile of the target", 0.99, "float"],
];
const ADVANCED_SETTINGS = [
  ["speed_correlation", "Speed correlation ρ", "between one customer's situations", 0.8, "float"],
  ["basquin_beta", "Basquin exponent β", "of the pseudo-damage", 6, "float"],
  ["spatial_step_m", "Spatial step Δx (m)", "of generated profiles", 0.05, "float"],
  ["band_low", "Band, lowest frequency (1/m)", "band_per_m[0]", 0.01, "float"],
  ["band_high", "Band, highest frequency (1/m)", "band_per_m[1]", 10, "float"],
  ["section_length_m", "Section length (m)", "stationary section", 200, "float"],
  ["theta_min", "θ minimum", "θ drawn truncated below at it", 0.2, "float"],
  ["speed_min_kmh", "Minimum speed (km/h)", "speeds drawn truncated below at it", 5, "float"],
  ["usage_concentration", "Usage concentration α₀", "Dirichlet usage model", 20, "float"],
  ["s0_scale", "S0 scale", "factor on every drawn S0", 1, "float"],
  ["speed_scale", "Speed scale", "factor on every drawn mean speed", 1, "float"],
  ["roads_per_situation", "Roads per situation k", "independent roads of L/k each; 1: one frozen road", 1, "int"],
  ["tyre_envelope_m", "Tyre envelope (m)", "road averaged over this contact length; 0: point contact", 0, "float"],
  ["bootstrap_replicates", "Bootstrap replicates", "for the design-quantile interval", 1000, "int"],
  ["confidence_level", "Confidence level", "of that interval", 0.95, "float"],
  ["chunk_size", "Chunk size", "simulated customers per task; blank: the server's choice", "", "int"],
];
// Factors on the vehicle's parameters, after the vehicle and its overrides.
const VEHICLE_SETTINGS = [
  ["tyre_stiffness_factor", "Tyre stiffness factor", "kt × this; 1.25 is the paper's stiffer tyre", 1, "float"],
  ["sprung_mass_factor", "Sprung mass factor", "× the sprung mass of every payload", 1, "float"],
  ["unsprung_mass_factor", "Unsprung mass factor", "× the unsprung mass", 1, "float"],
  ["suspension_stiffness_factor", "Suspension stiffness factor", "× ks", 1, "float"],
  ["suspension_damping_factor", "Suspension damping factor", "× cs", 1, "float"],
];

// The unit of each criterion's signal; its pseudo-damage Σ n·Δ^β is in this unit to the β
// (roadload.OUTPUT_UNITS, as roadload_service.campaigns.plots.damage_unit brackets them).
const SIGNAL_UNITS = {
  sprung_acceleration: "(m/s²)",
  unsprung_acceleration: "(m/s²)",
  suspension_travel: "m",
  tyre_force: "N",
  suspension_force: "N",
};

export function damageUnit(criterion, beta) {
  return `${SIGNAL_UNITS[criterion] || "(signal unit)"}^${beta}`;
}

// Labels of the settings the form does not show as fields, and of the vehicle's parameters.
const OTHER_LABELS = {
  criteria: "Criteria",
  band_per_m: "Band (1/m)",
  usage_model: "Usage model",
  s0_distribution: "S0 distribution",
  sprung_mass_kg: "Sprung mass per payload (kg)",
  unsprung_mass_kg: "Unsprung mass (kg)",
  suspension_stiffness_n_per_m: "Suspension stiffness ks (N/m)",
  suspension_damping_ns_per_m: "Suspension damping cs (N·s/m)",
  tyre_stiffness_n_per_m: "Tyre stiffness kt (N/m)",
};

registerLabels(OTHER_LABELS);
for (const [n, l] of [...MAIN_SETTINGS, ...ADVANCED_SETTINGS, ...VEHICLE_SETTINGS]) registerLabels({ [n]: l });

/** The form's label of a setting or vehicle parameter, e.g. "Simulated customers N". */
export function settingLabel(name) {
  for (const [n, l] of [...MAIN_SETTINGS, ...ADVANCED_SETTINGS, ...VEHICLE_SETTINGS]) if (n === name) return l;
  return OTHER_LABELS[name] || name.replaceAll("_", " ");
}

function settingValue(v) {
  if (Array.isArray(v)) return v.join(", ");
  if (v !== null && typeof v === "object") return Object.entries(v).map(([k, x]) => `${k}: ${num(x)}`).join(", ");
  return typeof v === "number" ? num(v, 6) : String(v);
}

export function statusText(c) {
  const pct = `${Math.round(c.progress * 100)} %`;
  return ACTIVE.has(c.status) ? `${c.status}, ${pct}` : c.status;
}

function label(c) {
  return c.name ? `#${c.id} ${c.name}` : `#${c.id} region ${c.region}`;
}

export function vehicleSummary(c) {
  const o = c.vehicle_overrides || {};
  const parts = Object.entries(o).map(([k, v]) => (k === "tyre_stiffness_factor" ? `kt × ${v}` : `${k} = ${v}`));
  // The settings' vehicle factors apply after the overrides.
  for (const [n, l] of VEHICLE_SETTINGS) {
    const f = (c.settings || {})[n];
    if (f !== undefined && f !== 1) parts.push(`${l.toLowerCase()} ${f}`);
  }
  return (c.vehicle_id ? `vehicle #${c.vehicle_id}` : "default vehicle") + (parts.length ? `, ${parts.join(", ")}` : "");
}

// -- list ---------------------------------------------------------------------------------------
const LIST_REFRESH_MS = 3000;
// A succeeded campaign's summary never changes: fetched once per page load, for its D(q*).
const summaries = new Map();
// What the user typed and ticked survives the list's refreshes and a visit to another page.
const listState = { text: "", status: "", picked: new Set() };

function owner(c) {
  return c.owner_name || `user #${c.owner_id}`;
}

async function designDamage(c) {
  if (!summaries.has(c.id)) summaries.set(c.id, get(`/campaigns/${c.id}/summary`).catch(() => null));
  const doc = await summaries.get(c.id);
  if (!doc) return null;
  const criterion = doc.settings.criteria[0];
  const interval = (doc.design_quantile_interval || {})[criterion];
  return interval ? { criterion, q: doc.settings.design_quantile, value: interval.estimate } : null;
}

function matches(c, text, status) {
  if (status && c.status !== status) return false;
  if (!text) return true;
  const hay = [label(c), c.region, owner(c), c.status, vehicleSummary(c)].join(" ").toLowerCase();
  return text
    .toLowerCase()
    .split(/\s+/)
    .filter(Boolean)
    .every((word) => hay.includes(word));
}

export async function renderList(main, ctx) {
  const filterIn = h("input", { type: "search", value: listState.text, placeholder: "name, region, owner…" });
  const filterF = field("Filter", filterIn);
  const statusSel = h(
    "select",
    {},
    h("option", { value: "" }, "any"),
    ["queued", "running", "succeeded", "failed", "cancelled"].map((v) => h("option", { value: v }, v)),
  );
  statusSel.value = listState.status;
  const statusF = field("Status", statusSel);
  const compareButton = h("button", { type: "button", class: "primary" }, "Compare selected");
  const pickedText = h("span", { class: "muted", "aria-live": "polite" });
  const body = h("div", { id: "campaign-list" });
  let items = [];

  const showPicked = () => {
    const n = listState.picked.size;
    compareButton.disabled = n === 0;
    pickedText.textContent = n ? `${n} selected` : "tick finished campaigns to compare them";
  };
  const draw = () => {
    const shown = items.filter((c) => matches(c, listState.text, listState.status));
    if (items.length === 0) return put(body, h("p", { class: "muted" }, "No campaigns yet."));
    if (shown.length === 0) return put(body, h("p", { class: "muted" }, "No campaign matches the filter."));
    const rows = shown.map((c) => {
      const done = c.status === "succeeded";
      const pick = h("input", {
        type: "checkbox",
        "aria-label": `Select ${label(c)}`,
        checked: listState.picked.has(c.id),
        disabled: !done,
        dataset: { campaign: String(c.id) },
      });
      pick.addEventListener("change", () => {
        if (pick.checked) listState.picked.add(c.id);
        else listState.picked.delete(c.id);
        showPicked();
      });
      const dCell = h("span", { class: "muted" }, done ? "…" : "–");
      if (done) {
        designDamage(c).then((d) => {
          dCell.className = "";
          dCell.textContent = d ? sci(d.value) : "–";
          if (d) dCell.title = `D(${d.q}) of ${d.criterion}`;
        });
      }
      const s = c.settings || {};
      return [
        h("span", {}, swatch(campaignColour(c.id)), h("a", { href: `#/campaigns/${c.id}` }, label(c))),
        // Comparing is a write (a stored comparison): viewers get no selection.
        ctx.canWrite ? h("span", { class: "pick" }, pick) : null,
        `${c.region} v${c.dataset_version_number}`,
        String(s.simulations_per_situation ?? "–"),
        s.profile_length_km === undefined ? "–" : num(s.profile_length_km),
        dCell,
        h("span", { class: `status ${c.status}` }, statusText(c)),
        owner(c),
        vehicleSummary(c),
        when(c.created_at),
      ];
    });
    put(
      body,
      table(
        null,
        ["Campaign", ctx.canWrite ? "Select" : null, "Region (dataset)", "N", "L (km)", "D(q*) first criterion", "Status", "Owner", "Vehicle", "Created"].filter(
          (x) => x !== null,
        ),
        rows.map((r) => r.filter((x) => x !== null)),
      ),
      h("p", { class: "explain" }, "D(q*): the design-quantile pseudo-damage (q* = 0.99 by default) of the campaign's first criterion. ", helpLink("damage")),
    );
  };
  const load = async () => {
    items = (await get("/campaigns", { limit: 100 })).items;
    // A campaign deleted since it was ticked cannot be compared.
    for (const id of [...listState.picked]) if (!items.some((c) => c.id === id && c.status === "succeeded")) listState.picked.delete(id);
    showPicked();
    draw();
    // While a campaign runs, the list keeps its status column current.
    if (items.some((c) => ACTIVE.has(c.status))) {
      const timer = setTimeout(() => {
        if (main.isConnected) load().catch(() => {});
      }, LIST_REFRESH_MS);
      ctx.onLeave(() => clearTimeout(timer));
    }
  };
  filterIn.addEventListener("input", () => {
    listState.text = filterIn.value.trim();
    draw();
  });
  statusSel.addEventListener("change", () => {
    listState.status = statusSel.value;
    draw();
  });
  compareButton.addEventListener("click", () => {
    const ids = [...listState.picked].sort((a, b) => a - b);
    ctx.go(`#/compare?ids=${ids.join(",")}`);
  });
  put(
    main,
    h("h1", {}, "Campaigns"),
    ctx.canWrite ? h("p", {}, h("a", { class: "button", href: "#/campaigns/new" }, "New campaign")) : null,
    h("div", { class: "row list-tools", role: "search", "aria-label": "Filter campaigns" }, filterF.wrap, statusF.wrap, ctx.canWrite ? h("div", { class: "actions" }, compareButton, pickedText) : null),
    body,
  );
  await load();
}

// -- form ---------------------------------------------------------------------------------------
// The size of a campaign is asked for, never implied: a blank N or L would run the paper's
// full size (N = 50, L = 20 km), minutes of work the user did not choose.
const REQUIRED_SIZES = { simulations_per_situation: "N = 50", profile_length_km: "L = 20 km" };

function numberInput(name, value, kind) {
  return h("input", {
    name,
    required: name in REQUIRED_SIZES,
    "aria-required": name in REQUIRED_SIZES ? "true" : undefined,
    type: "number",
    step: kind === "int" ? "1" : "any",
    inputmode: kind === "int" ? "numeric" : "decimal",
    value: value === "" ? "" : String(value),
  });
}

/**
 * The form's fields: inputs, campaign settings (paper's values prefilled), advanced settings.
 * Shared with the study form (views/studies.js), whose baseline is a campaign's settings.
 * Returns the three sections, `errors` (field name -> {input, error}, for `placeErrors`) and
 * `loadVersions`, which fills the dataset versions of the chosen region.
 */
export function campaignFields(regions, vehicles) {
  const errors = {}; // field name -> {input, error}
  const add = (name, f) => {
    errors[name] = f;
    return f.wrap;
  };

  const nameIn = field("Name", h("input", { name: "name", maxlength: 128, placeholder: "e.g. A baseline" }));
  const regionSel = h("select", { name: "region_id" }, regions.map((r) => h("option", { value: r.id }, `${r.name}`)));
  const regionF = field("Region", regionSel);
  const versionSel = h("select", { name: "dataset_version_id" });
  const versionF = field("Dataset version", versionSel);
  const loadVersions = async () => {
    const versions = await getAll(`/regions/${regionSel.value}/versions`);
    put(
      versionSel,
      h("option", { value: "" }, "latest"),
      versions.map((v) => h("option", { value: v.id }, `v${v.number}: ${v.reason}`)),
    );
  };
  regionSel.addEventListener("change", loadVersions);
  const vehicleSel = h(
    "select",
    { name: "vehicle_id" },
    h("option", { value: "" }, "roadload default quarter car"),
    vehicles.map((v) => h("option", { value: v.id }, `${v.name} (#${v.id})`)),
  );
  const vehicleF = field("Vehicle", vehicleSel);
  const seedF = field("Seed", numberInput("seed", 1, "int"), "blank: random, recorded");

  const criteria = h(
    "fieldset",
    {},
    h("legend", {}, "Criteria"),
    CRITERIA.map(([value, text], i) => {
      const id = `crit-${value}`;
      return h(
        "div",
        {},
        h("input", { type: "checkbox", id, name: "criteria", value, checked: i < 2 }),
        " ",
        h("label", { for: id }, `${value} (${text})`),
      );
    }),
  );
  const usageSel = h(
    "select",
    { name: "usage_model" },
    h("option", { value: "" }, "automatic (survey rows if any, else Dirichlet)"),
    h("option", { value: "dirichlet" }, "dirichlet"),
    h("option", { value: "survey" }, "survey"),
  );
  const s0Sel = h(
    "select",
    { name: "s0_distribution" },
    h("option", { value: "normal" }, "normal"),
    h("option", { value: "lognormal" }, "lognormal"),
    h("option", { value: "gamma" }, "gamma"),
  );
  const inputs = h(
    "fieldset",
    {},
    h("legend", {}, "Inputs"),
    h("div", { class: "fields" }, add("name", nameIn), add("region_id", regionF), add("dataset_version_id", versionF), add("vehicle_id", vehicleF), add("seed", seedF)),
  );
  const campaign = h(
    "fieldset",
    {},
    h("legend", {}, "Campaign"),
    h("div", { class: "fields" }, MAIN_SETTINGS.map(([n, l, hint, d, k]) => add(n, field(l, numberInput(n, d, k), hint)))),
    h("div", { class: "fields" }, VEHICLE_SETTINGS.map(([n, l, hint, d, k]) => add(n, field(l, numberInput(n, d, k), hint)))),
    criteria,
  );
  const advanced = h(
    "details",
    {},
    h("summary", {}, "Advanced settings"),
    h(
      "div",
      { class: "fields" },
      ADVANCED_SETTINGS.map(([n, l, hint, d, k]) => add(n, field(l, numberInput(n, d, k), hint))),
      add("usage_model", field("Usage model", usageSel)),
      add("s0_distribution", field("S0 distribution", s0Sel, "law of S0 with the table's mean and std")),
    ),
  );
  return { errors, loadVersions, inputs, campaign, advanced };
}

export async function renderForm(main, ctx) {
  if (!ctx.canWrite) {
    put(main, h("h1", {}, "New campaign"), h("p", {}, "Your role can view campaigns but not start them."));
    return;
  }
  const [regions, vehicles] = await Promise.all([getAll("/regions"), getAll("/vehicles")]);
  const { errors, loadVersions, inputs, campaign, advanced } = campaignFields(regions, vehicles);
  const submitError = h("p", { class: "error", role: "alert" });
  const form = h(
    "form",
    { novalidate: true, "aria-labelledby": "form-title" },
    h("h1", { id: "form-title" }, "New campaign"),
    h("p", { class: "muted" }, "Prefilled with the settings of Fauriat et al. (2015); smaller N and L run faster."),
    inputs,
    campaign,
    advanced,
    h("div", { class: "actions" }, h("button", { class: "primary", type: "submit" }, "Start campaign")),
    submitError,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const f of Object.values(errors)) showError(f.error, null, f.input);
    showError(submitError, null);
    if (!sizesGiven(form, errors)) return showError(submitError, { message: "Check the fields marked above." });
    const body = collect(form);
    const button = form.querySelector('button[type="submit"]');
    button.disabled = true;
    try {
      const created = await post("/campaigns", body);
      announce(`Campaign ${created.id} started`);
      ctx.go(`#/campaigns/${created.id}`);
    } catch (err) {
      placeErrors(err, errors, submitError);
    } finally {
      button.disabled = false;
    }
  });
  put(main, form);
  await loadVersions();
}

/**
 * Mark a blank N or L beside its field; true when both are given. A blank size is not sent
 * (the server would fill in the paper's), so the user chooses it.
 */
export function sizesGiven(form, fields) {
  let ok = true;
  for (const [name, paper] of Object.entries(REQUIRED_SIZES)) {
    const input = form.elements[name];
    if (input && input.value.trim() === "") {
      ok = false;
      showError(fields[name].error, { message: `Required: give a value (the paper's ${paper}; smaller runs faster).` }, fields[name].input);
    }
  }
  return ok;
}

/** The POST /campaigns body of a form made of `campaignFields`. */
export function collect(form) {
  const v = (name) => form.elements[name].value.trim();
  const number = (name) => (v(name) === "" ? undefined : Number(v(name)));
  const body = { name: v("name"), region_id: Number(v("region_id")) };
  if (v("dataset_version_id")) body.dataset_version_id = Number(v("dataset_version_id"));
  if (v("vehicle_id")) body.vehicle_id = Number(v("vehicle_id"));
  if (number("seed") !== undefined) body.seed = number("seed");
  for (const [n] of [...MAIN_SETTINGS, ...VEHICLE_SETTINGS, ...ADVANCED_SETTINGS]) {
    if (n === "band_low" || n === "band_high") continue;
    if (number(n) !== undefined) body[n] = number(n);
  }
  if (number("band_low") !== undefined && number("band_high") !== undefined) {
    body.band_per_m = [number("band_low"), number("band_high")];
  }
  if (v("usage_model")) body.usage_model = v("usage_model");
  if (v("s0_distribution") !== "normal") body.s0_distribution = v("s0_distribution");
  body.criteria = [...form.querySelectorAll('input[name="criteria"]:checked')].map((c) => c.value);
  return body;
}

/**
 * Put a 422's per-field messages next to their fields, all at once and each once; what names
 * no field of the form goes next to the button (`fallback`), which otherwise only points up.
 */
export function placeErrors(err, fields, fallback) {
  const byField = new Map(); // field name -> its messages
  const rest = [];
  const list = (err.errors || []).filter((e) => e.message || e.msg);
  for (const e of list) {
    let name = errorField(e);
    if (name === "band_per_m") name = "band_low";
    if (!name || !fields[name]) {
      // A setting named in the message ("profile_length_km must be …") goes next to that field.
      name = Object.keys(fields)
        .sort((a, b) => b.length - a.length)
        .find((n) => new RegExp(`\\b${n}\\b`).test(e.message || e.msg));
    }
    if (name && fields[name]) byField.set(name, [...(byField.get(name) || []), e]);
    else rest.push(e);
  }
  if (list.length === 0) {
    const named = Object.keys(fields)
      .sort((a, b) => b.length - a.length)
      .find((n) => new RegExp(`\\b${n}\\b`).test(err.message));
    if (named) byField.set(named, [{ field: named, message: err.message }]);
    else rest.push({ message: err.message });
  }
  for (const [name, errors] of byField) {
    // Beside its field the label is already there: the message alone.
    const text = errors.map((e) => plainWords(e.message || e.msg)).join("; ");
    showError(fields[name].error, { message: text }, fields[name].input);
  }
  if (rest.length) showError(fallback, { message: rest.map((e) => e.message || e.msg).join("; "), errors: rest });
  else {
    const n = byField.size;
    showError(fallback, { message: n === 1 ? "Check the field marked above." : `Check the ${n} fields marked above.` });
  }
  const first = byField.keys().next();
  if (!first.done) fields[first.value].input.focus?.();
}

// -- detail -------------------------------------------------------------------------------------
export async function renderDetail(main, ctx, id) {
  const c = await get(`/campaigns/${id}`);
  const progress = h("progress", { max: "1", value: String(c.progress), "aria-label": "Campaign progress" });
  const statusEl = h("span", { class: `status ${c.status}` }, c.status);
  const eta = h("span", { class: "muted" });
  const chunks = h("span", { class: "muted" });
  const actionError = h("p", { class: "error", role: "alert" });
  // Viewers get no cancel button at all (not a hidden one).
  const cancel = ctx.canWrite ? h("button", { type: "button", class: "danger" }, "Cancel campaign") : null;
  const results = h("div", { id: "results" });

  const show = (s) => {
    statusEl.textContent = s.status;
    statusEl.className = `status ${s.status}`;
    progress.value = s.progress;
    progress.setAttribute("aria-valuetext", `${Math.round(s.progress * 100)} %`);
    chunks.textContent = `${s.chunks_done} of ${s.chunks_total} chunks`;
    eta.textContent = ACTIVE.has(s.status) && s.eta_s !== null && s.eta_s !== undefined ? `about ${duration(s.eta_s)} left` : "";
    if (cancel) cancel.hidden = !ACTIVE.has(s.status);
    if (s.error) showError(actionError, { message: `The campaign failed: ${s.error}` });
  };
  cancel?.addEventListener("click", async () => {
    showError(actionError, null);
    if (!confirm(`Cancel campaign #${id}? It stops, and its results will not be computed.`)) return;
    cancel.disabled = true;
    try {
      await post(`/campaigns/${id}/cancel`);
      announce("Cancellation requested");
    } catch (err) {
      showError(actionError, err);
    } finally {
      cancel.disabled = false;
    }
  });

  // The form's labels, with the canonical (API, CLI) name beside them for scripts and reports.
  const named = (k) => h("span", { title: k }, settingLabel(k), " ", h("code", { class: "muted small" }, k));
  const settingsRows = Object.entries(c.settings).map(([k, v]) => [named(k), settingValue(v)]);
  const vehicleRows = Object.entries(c.vehicle).map(([k, v]) => [named(k), settingValue(v)]);
  put(
    main,
    h("h1", {}, swatch(campaignColour(c.id)), `Campaign ${label(c)}`),
    h(
      "p",
      {},
      `Region ${c.region}, dataset v${c.dataset_version_number}; ${vehicleSummary(c)}; seed ${c.seed}. `,
      c.parent_id ? h("a", { href: `#/campaigns/${c.parent_id}` }, `Variant of #${c.parent_id}.`) : null,
    ),
    h(
      "section",
      { class: "panel", "aria-label": "Progress" },
      h("div", { class: "row" }, h("span", {}, "Status: ", statusEl), chunks, eta),
      progress,
      h("div", { class: "actions" }, cancel),
      actionError,
    ),
    h("details", {}, h("summary", {}, "Settings and vehicle"), table(null, ["Setting", "Value"], settingsRows), table(null, ["Vehicle parameter", "Value"], vehicleRows)),
    results,
  );
  show(c);

  if (ACTIVE.has(c.status)) {
    const stop = watchCampaign(id, show, async (last) => {
      show({ ...c, ...last });
      if (last.status === "deleted") return showError(actionError, { message: "This campaign was deleted." });
      if (last.status === "succeeded") await renderResults(results, ctx, c);
      if (ctx.canWrite && main.isConnected) main.append(deleteBlock(ctx, c));
    });
    ctx.onLeave(stop);
  } else if (c.status === "succeeded") {
    await renderResults(results, ctx, c);
  }
  if (ctx.canWrite && !ACTIVE.has(c.status)) main.append(deleteBlock(ctx, c));
}

function deleteBlock(ctx, c) {
  const error = h("p", { class: "error", role: "alert" });
  const button = h("button", { type: "button", class: "danger" }, "Delete this campaign");
  button.addEventListener("click", async () => {
    if (!confirm(`Delete campaign #${c.id} and its result files?`)) return;
    try {
      await del(`/campaigns/${c.id}`);
      ctx.go("#/campaigns");
    } catch (err) {
      showError(error, err);
    }
  });
  return h("section", {}, h("h2", {}, "Delete"), button, error);
}

async function renderResults(el, ctx, c) {
  // The summary: result.json without its per-customer arrays (M of them, up to a million);
  // the customers are paged below, and downloaded whole through the links.
  const doc = await get(`/campaigns/${c.id}/summary`);
  const criteria = doc.settings.criteria;
  const q = doc.settings.design_quantile;
  const stem = `campaign-${c.id}`;
  const quantileKeys = Object.keys(doc.quantiles[criteria[0]]);
  const variant = ctx.canWrite ? await variantForm(ctx, c) : null;

  put(
    el,
    h("h2", {}, "Results"),
    h(
      "div",
      { class: "actions", role: "group", "aria-label": "Downloads" },
      download(`${API}/campaigns/${c.id}/results`, "Result (JSON)", `${stem}.json`),
      download(`${API}/campaigns/${c.id}/results.csv`, "Virtual customers (CSV)", `${stem}-customers.csv`),
      download(`${API}/campaigns/${c.id}/simulations.csv`, "Simulated profiles (CSV)", `${stem}-simulations.csv`),
      download(`${API}/campaigns/${c.id}/report.html`, "Download report (HTML, prints to PDF)", `${stem}-report.html`),
      doc.customer_arrays
        ? download(`${API}/campaigns/${c.id}/result.json.customers.bin`, "Customer arrays (binary, beside the JSON)", `${stem}.json.customers.bin`)
        : null,
    ),
    ctx.canWrite ? h("p", {}, h("a", { class: "button", href: `#/campaigns/${c.id}/schedule` }, "Derive a schedule")) : null,
    damageDefinition(doc.settings.basquin_beta, criteria.map((cr) => `${damageUnit(cr, doc.settings.basquin_beta)} for ${cr}`).join(", ")),
    table(
      `Population pseudo-damage quantiles (β = ${doc.settings.basquin_beta}, at ${km(doc.settings.mileage_km)} km)`,
      ["Quantile", ...criteria.map((cr) => `${cr}, ${damageUnit(cr, doc.settings.basquin_beta)}`)],
      [
        ...quantileKeys.map((k) => [`${Number(k) * 100} %`, ...criteria.map((cr) => sci(doc.quantiles[cr][k]))]),
        [
          `D(${q}) ${Math.round(doc.design_quantile_interval[criteria[0]].confidence_level * 100)} % interval`,
          ...criteria.map((cr) => {
            const i = doc.design_quantile_interval[cr];
            return `${sci(i.low)} … ${sci(i.high)}`;
          }),
        ],
      ],
    ),
    await lifeBlock(c, criteria),
    h("div", { class: "grid" }, criteria.map((cr) => plotBlock(`Quantile plot: ${cr}`, `/campaigns/${c.id}/plots/quantile?criterion=${cr}`, `${stem}-quantile-${cr}`))),
    h("div", { class: "grid" }, plotBlock("Damage share per life situation", `/campaigns/${c.id}/plots/contributions`, `${stem}-contributions`), ...criteria.map((cr) => plotBlock(`Convergence: ${cr}`, `/campaigns/${c.id}/plots/convergence?criterion=${cr}`, `${stem}-convergence-${cr}`))),
    spectraBlock(c, doc, stem),
    drillDown(c, criteria),
    customerPages(c, criteria),
    variant,
  );
}

/**
 * Load spectra (issue 14): per criterion, the range-exceedance spectra of the 50 / 90 / 99 %
 * customers and the 99 % customer's range × mean matrix, with their CSV. The plots are fetched
 * when the reader opens them: the matrix is recomputed by the API from the customer's roads,
 * and a page that is only glanced at should not cost that. A result of an earlier release
 * holds no spectra; the section then says so and fetches nothing.
 */
function spectraBlock(c, doc, stem) {
  const criteria = doc.settings.criteria;
  const heading = h("h2", {}, "Load spectra");
  if (!doc.spectra) {
    return h("section", { id: "spectra" }, heading, h("p", { class: "muted" }, "This result holds no load spectra: it was computed by an earlier release. Run the campaign again to have them."));
  }
  const plots = h("div", { class: "grid" });
  const details = h(
    "details",
    {},
    h("summary", {}, "Exceedance spectra of the 50, 90 and 99 % customers and the 99 % customer's range × mean matrix, per criterion"),
    plots,
  );
  details.addEventListener("toggle", () => {
    if (!details.open || plots.childElementCount) return;
    put(
      plots,
      criteria.flatMap((cr) => [
        plotBlock(`Range exceedance: ${cr}`, `/campaigns/${c.id}/plots/spectra?criterion=${cr}`, `${stem}-spectra-${cr}`),
        plotBlock(`Range × mean, 99 % customer: ${cr}`, `/campaigns/${c.id}/plots/range-mean?criterion=${cr}&quantile=0.99`, `${stem}-range-mean-${cr}`),
      ]),
    );
  });
  return h(
    "section",
    { id: "spectra" },
    heading,
    h(
      "p",
      { class: "explain" },
      `Rainflow cycles over the target mileage (${km(doc.settings.mileage_km)} km) of single virtual customers: those at the 50, 90 and 99 % ranks of each criterion's damage. `,
      "The exceedance spectrum counts the cycles whose range is at or above each level; the range × mean matrix counts them per range and mean bin (colour: cycles, on a log scale). ",
      helpLink("damage"),
    ),
    h(
      "div",
      { class: "actions", role: "group", "aria-label": "Spectra downloads" },
      download(`${API}/campaigns/${c.id}/spectra.csv`, "Spectra of the 50, 90 and 99 % customers (CSV)", `${stem}-spectra.csv`),
      criteria.map((cr) => download(`${API}/campaigns/${c.id}/range-mean.csv?criterion=${cr}&quantile=0.99`, `Range × mean, 99 % customer, ${cr} (CSV)`, `${stem}-range-mean-${cr}.csv`)),
    ),
    details,
  );
}

/**
 * The fatigue life of each population quantile, against the campaign's own D(q*) and against a
 * chosen reference campaign's (GET /campaigns/{id}/life); the interval of the ratio is a
 * comparison's, one click away.
 */
async function lifeBlock(c, criteria) {
  const others = (await getAll("/campaigns", { status: "succeeded" })).filter(
    (o) => o.settings.mileage_km === c.settings.mileage_km && o.settings.basquin_beta === c.settings.basquin_beta,
  );
  const refSel = h(
    "select",
    { name: "life_reference" },
    h("option", { value: String(c.id) }, "this campaign (its own target)"),
    others.filter((o) => o.id !== c.id).map((o) => h("option", { value: String(o.id) }, label(o))),
  );
  const critSel = h("select", { name: "life_criterion" }, criteria.map((cr) => h("option", { value: cr }, cr)));
  const out = h("div", { "aria-live": "polite" });
  const error = h("p", { class: "error", role: "alert" });
  const pct = (k) => `${Math.round(Number(k) * 1000) / 10} %`;
  const load = async () => {
    showError(error, null);
    try {
      const t = await get(`/campaigns/${c.id}/life`, { criterion: critSel.value, reference_campaign_id: refSel.value });
      const own = t.reference.campaign_id === c.id;
      const rows = [
        [h("span", {}, swatch(campaignColour(c.id)), `own target D(${t.design_quantile}) = ${sci(t.own.target_damage)}`), ...t.quantiles.map((k) => km(t.own.life_km[k]))],
      ];
      if (!own) {
        rows.push([
          h("span", {}, swatch(t.reference.color), `${t.reference.label}'s D(${t.design_quantile}) = ${sci(t.reference.target_damage)}`),
          ...t.quantiles.map((k) => km(t.reference.life_km[k])),
        ]);
      }
      put(
        out,
        table(
          `Mean fatigue life (km) of the customers at each population quantile, ${t.criterion}`,
          ["Target damage R_t", ...t.quantiles.map(pct)],
          rows,
        ),
        h(
          "p",
          { class: "explain" },
          `M_fl(q) = R_t / D(q) · ${km(t.mileage_km)} km. `,
          own
            ? `Against its own target the design customer (${pct(t.design_quantile)}) lives exactly the target mileage. `
            : `Against ${t.reference.label}, this campaign's design customer lives ${percent(t.life_ratio)} of the reference's life (${km(t.reference.design_life_km)} km). For the interval of that ratio, `,
          own ? null : h("a", { href: `#/compare?ids=${[t.reference.campaign_id, c.id].join(",")}&reference=${t.reference.campaign_id}` }, "compare the two"),
          own ? null : ". ",
          helpLink("life"),
        ),
      );
    } catch (err) {
      showError(error, err);
    }
  };
  refSel.addEventListener("change", load);
  critSel.addEventListener("change", load);
  await load();
  return h(
    "section",
    { id: "life" },
    h("h2", {}, "Fatigue life"),
    h("div", { class: "row" }, field("Reference (sets the target)", refSel).wrap, field("Criterion", critSel).wrap),
    out,
    error,
  );
}

const CUSTOMER_PAGE = 20;

function customerPages(c, criteria) {
  const order = h("select", {}, h("option", { value: "severity" }, "most damaged first"), h("option", { value: "index" }, "by index"));
  const sel = h("select", {}, criteria.map((cr) => h("option", { value: cr }, cr)));
  const prev = h("button", { type: "button" }, "Previous");
  const next = h("button", { type: "button" }, "Next");
  const out = h("div", { "aria-live": "polite" });
  const error = h("p", { class: "error", role: "alert" });
  let offset = 0;
  const load = async () => {
    showError(error, null);
    try {
      const page = await get(`/campaigns/${c.id}/customers`, { criterion: sel.value, order: order.value, limit: CUSTOMER_PAGE, offset });
      prev.disabled = page.links.prev === null;
      next.disabled = page.links.next === null;
      const first = page.items.length ? page.offset + 1 : 0;
      put(
        out,
        table(
          `Virtual customers ${first}–${page.offset + page.items.length} of ${page.total}`,
          ["Customer", "Simulated customer s", ...criteria.map((cr) => `Damage ${cr}`), "Most used situation"],
          page.items.map((v) => {
            const [key, share] = Object.entries(v.usage_percent).reduce((a, b) => (b[1] > a[1] ? b : a));
            return [String(v.customer), String(v.simulated_customer), ...criteria.map((cr) => sci(v.damage[cr])), `${key} (${num(share, 3)} %)`];
          }),
        ),
      );
    } catch (err) {
      showError(error, err);
    }
  };
  const restart = () => {
    offset = 0;
    load();
  };
  sel.addEventListener("change", restart);
  order.addEventListener("change", restart);
  prev.addEventListener("click", () => {
    offset = Math.max(0, offset - CUSTOMER_PAGE);
    load();
  });
  next.addEventListener("click", () => {
    offset += CUSTOMER_PAGE;
    load();
  });
  load();
  return h(
    "section",
    { id: "customers" },
    h("h2", {}, "Virtual customers"),
    h("p", { class: "explain" }, "Each virtual customer is a usage drawn from the region's survey, applied to one simulated customer's damages, at the target mileage. ", helpLink("virtual")),
    h("div", { class: "row" }, field("Order", order).wrap, field("Criterion", sel).wrap),
    out,
    h("div", { class: "actions", role: "group", "aria-label": "Customer pages" }, prev, next),
    error,
  );
}

/**
 * The draw cells and downloads of one drill-down row whose situation is k > 1 roads (the API's
 * `roads`): a road selector, and S0, θ and the CSV / OpenCRG links of the chosen road, which
 * follow the selector (road= of the road routes). Road 0 is chosen as the row opens.
 */
function roadChoice(c, s) {
  const base = `${API}/campaigns/${c.id}/simulations/${s.s}/situations/${s.situation}`;
  const stem = `road-c${c.id}-s${s.s}-j${s.situation}`;
  const select = h(
    "select",
    { "aria-label": `Road of simulated customer ${s.s}, ${s.road_type}, ${s.payload}` },
    s.roads.map((r) => h("option", { value: String(r.road) }, String(r.road))),
  );
  const s0 = h("span", { class: "road-s0" });
  const theta = h("span", { class: "road-theta" });
  const csv = download("", "CSV");
  const crg = download("", "OpenCRG");
  const show = () => {
    const r = s.roads.find((x) => x.road === Number(select.value));
    s0.textContent = num(r.s0_m3 * 1e6);
    theta.textContent = num(r.theta);
    csv.href = `${base}/road.csv?road=${r.road}`;
    csv.download = `${stem}-r${r.road}.csv`;
    crg.href = `${base}/road.crg?road=${r.road}`;
    crg.download = `${stem}-r${r.road}.crg`;
  };
  select.addEventListener("change", show);
  show();
  return { select, s0, theta, links: h("span", { class: "actions" }, csv, crg) };
}

function drillDown(c, criteria) {
  const sel = h("select", {}, criteria.map((cr) => h("option", { value: cr }, cr)));
  const countIn = h("input", { type: "number", min: "1", max: "100", value: "10", step: "1" });
  const out = h("div", { "aria-live": "polite" });
  const error = h("p", { class: "error", role: "alert" });
  const load = async () => {
    showError(error, null);
    try {
      const list = await get(`/campaigns/${c.id}/simulations`, { criterion: sel.value, limit: countIn.value || 10 });
      const caption = `The ${list.items.length} most damaging of ${list.total} simulated profiles (${list.criterion})`;
      // roads_per_situation k > 1: the API lists each item's k roads; k = 1 items have none,
      // and their table is the one of before.
      const k = Math.max(1, ...list.items.map((s) => (s.roads ? s.roads.length : 1)));
      if (k > 1) {
        put(
          out,
          h("p", { class: "explain" }, `In this campaign each life situation's L is ${k} roads of L/${k}, each drawn with its own S0 and θ (the speed is shared): a row's pseudo-damage is the sum over its ${k} roads. Choose a road to see its draws and download it.`),
          table(
            caption,
            ["Simulated customer s", "Life situation", `Road (0…${k - 1})`, "S0 (10⁻⁶ m³)", "θ", "Speed (km/h)", `Pseudo-damage (per L, ${k} roads)`, "Chosen road"],
            list.items.map((s) => {
              const road = roadChoice(c, s);
              return [String(s.s), `${s.road_type}, ${s.payload}`, road.select, road.s0, road.theta, num(s.speed_kmh), sci(s.damage), road.links];
            }),
          ),
        );
        return;
      }
      put(
        out,
        table(
          caption,
          ["Simulated customer s", "Life situation", "S0 (10⁻⁶ m³)", "θ", "Speed (km/h)", "Pseudo-damage (per L)", "Road"],
          list.items.map((s) => [
            String(s.s),
            `${s.road_type}, ${s.payload}`,
            num(s.s0_m3 * 1e6),
            num(s.theta),
            num(s.speed_kmh),
            sci(s.damage),
            h(
              "span",
              { class: "actions" },
              download(`${API}/campaigns/${c.id}/simulations/${s.s}/situations/${s.situation}/road.csv`, "CSV", `road-c${c.id}-s${s.s}-j${s.situation}.csv`),
              download(`${API}/campaigns/${c.id}/simulations/${s.s}/situations/${s.situation}/road.crg`, "OpenCRG", `road-c${c.id}-s${s.s}-j${s.situation}.crg`),
            ),
          ]),
        ),
      );
    } catch (err) {
      showError(error, err);
    }
  };
  sel.addEventListener("change", load);
  countIn.addEventListener("change", load);
  load();
  return h(
    "section",
    { id: "drilldown" },
    h("h2", {}, "Most damaging simulated profiles"),
    h(
      "p",
      { class: "explain" },
      "A simulated profile is one simulated customer's road in one life situation, at length L. A virtual customer (the table above) mixes one simulated customer's 15 situations by its usage, so the most severe virtual customers are not these rows. ",
      helpLink("simulated"),
    ),
    h("div", { class: "row" }, field("Criterion", sel).wrap, field("How many", countIn).wrap),
    out,
    error,
  );
}

async function variantForm(ctx, c) {
  const vehicles = await getAll("/vehicles");
  const fields = {};
  const kt = field("Tyre stiffness factor", numberInput("tyre_stiffness_factor", 1.25, "float"), "kt × this, on the campaign's vehicle");
  const veh = field(
    "Vehicle",
    h(
      "select",
      { name: "vehicle_id" },
      h("option", { value: "" }, "this campaign's vehicle"),
      vehicles.map((v) => h("option", { value: v.id }, `${v.name} (#${v.id})`)),
    ),
  );
  const name = field("Name", h("input", { name: "name", maxlength: 128, value: `${c.name || c.region} kt×1.25` }));
  fields.vehicle_overrides = kt;
  fields.vehicle_id = veh;
  fields.name = name;
  kt.input.addEventListener("input", () => {
    name.input.value = `${c.name || c.region} kt×${kt.input.value}`;
  });
  const error = h("p", { class: "error", role: "alert" });
  const form = h(
    "form",
    { class: "panel", "aria-labelledby": "variant-title", novalidate: true },
    h("h2", { id: "variant-title" }, "Run a variant"),
    h("p", { class: "muted" }, "Same seed, dataset version and settings (hence the same roads and speeds); only the vehicle changes."),
    h("div", { class: "row" }, veh.wrap, kt.wrap, name.wrap),
    h("button", { class: "primary", type: "submit" }, "Run variant"),
    error,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const f of Object.values(fields)) showError(f.error, null, f.input);
    showError(error, null);
    const body = { name: name.input.value.trim() };
    if (veh.input.value) body.vehicle_id = Number(veh.input.value);
    const factor = kt.input.value.trim();
    if (factor !== "" && Number(factor) !== 1) body.vehicle_overrides = { tyre_stiffness_factor: Number(factor) };
    try {
      const created = await post(`/campaigns/${c.id}/variants`, body);
      ctx.go(`#/campaigns/${created.id}`);
    } catch (err) {
      placeErrors(err, fields, error);
    }
  });
  return form;
}

export { label as campaignLabel };
