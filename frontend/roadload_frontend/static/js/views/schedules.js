// Proving-ground schedules (issue 14): from a succeeded campaign, the whole laps of test events
// (generated ISO 8608 roads or accepted estimations, at a speed and payload) that reproduce its
// target damage on every criterion and Basquin slope. The form ("derive a schedule", reached
// from a campaign's results), a running schedule's status, and a finished one's laps, km,
// ratios and load spectra.
import { API, del, get, post } from "../api.js";
import { plotBlock } from "../plots.js";
import { announce, download, field, h, km, num, plainWords, put, sci, showError, table } from "../ui.js";
import { campaignLabel, placeErrors } from "./campaigns.js";
import { ACTIVE, followJob } from "./follow.js";

const PAYLOADS = ["0%", "50%", "100%"];

function label(s) {
  return s.name ? `#${s.id} ${s.name}` : `#${s.id}`;
}

// -- form ---------------------------------------------------------------------------------------
/** The events editor: one row per event, each field with its own error line. */
function eventsEditor() {
  const rows = h("div", { class: "event-rows" });
  const list = []; // [{row, fields: {name, road, speed_kmh, payload, lap_km}}]

  const addRow = (values = {}) => {
    const input = (name, attrs = {}) => h("input", { name: `event_${name}`, ...attrs });
    const fields = {
      name: field("", input("name", { value: values.name || "", placeholder: "e.g. cobbles" })),
      road: field("", input("road", { value: values.road || "", placeholder: "C:2:7 or estimation:12" }), "ISO 8608 CLASS[:length_km[:seed]], or estimation:<id>"),
      speed_kmh: field("", input("speed_kmh", { type: "number", min: "0", step: "any", value: values.speed_kmh ?? "" })),
      payload: field("", h("select", { name: "event_payload" }, PAYLOADS.map((p) => h("option", { value: p }, p)))),
      lap_km: field("", input("lap_km", { type: "number", min: "0", step: "any", value: values.lap_km ?? "" }), "default: the road's length"),
    };
    fields.payload.input.value = values.payload || "50%";
    const remove = h("button", { type: "button" }, "Remove");
    const row = h("div", { class: "row event-row" }, ...Object.values(fields).map((f) => f.wrap), remove);
    const entry = { row, fields, remove };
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
  const TITLES = { name: "name", road: "road", speed_kmh: "speed (km/h)", payload: "payload", lap_km: "km per lap" };
  // Rows are labelled by position ("Event 2 road"), so the labels follow a removal.
  const renumber = () =>
    list.forEach((e, i) => {
      for (const [key, f] of Object.entries(e.fields)) f.wrap.querySelector("label").textContent = `Event ${i + 1} ${TITLES[key]}`;
      e.remove.setAttribute("aria-label", `Remove event ${i + 1}`);
    });

  const add = h("button", { type: "button" }, "Add event");
  add.addEventListener("click", () => addRow().fields.name.input.focus());
  const error = h("p", { class: "error", role: "alert" });
  const fieldset = h("fieldset", {}, h("legend", {}, "Events"), rows, h("div", { class: "actions" }, add), error);

  const collectEvents = () =>
    list.map(({ fields }) => {
      const e = { name: fields.name.input.value.trim(), road: fields.road.input.value.trim(), payload: fields.payload.input.value };
      const speed = fields.speed_kmh.input.value.trim();
      // A number the API can judge; an empty field is sent as nothing, and refused there.
      if (speed !== "") e.speed_kmh = Number(speed);
      const lap = fields.lap_km.input.value.trim();
      if (lap !== "") e.lap_km = Number(lap);
      return e;
    });

  const clear = () => {
    showError(error, null);
    for (const { fields } of list) for (const f of Object.values(fields)) showError(f.error, null, f.input);
  };

  /**
   * Put each error naming an event ("events[1].road", or a body error at events.1.speed_kmh)
   * beside that event's field; return whether any was placed.
   */
  const placeEventErrors = (err) => {
    let placed = 0;
    const byInput = new Map();
    for (const e of err.errors || []) {
      let m = /^events\[(\d+)\]\.(\w+)$/.exec(e.field || "");
      if (!m) m = /^body\.events\.(\d+)\.(\w+)/.exec(e.loc || "");
      const f = m && list[Number(m[1])]?.fields[m[2]];
      if (!f) continue;
      byInput.set(f, [...(byInput.get(f) || []), plainWords(e.message || e.msg)]);
      placed += 1;
    }
    for (const [f, messages] of byInput) showError(f.error, { message: messages.join("; ") }, f.input);
    const first = byInput.keys().next();
    if (!first.done) first.value.input.focus();
    if (!placed && (err.errors || []).some((e) => (e.field || "") === "events")) {
      showError(error, err);
      placed = 1;
    }
    return placed > 0;
  };
  return { fieldset, addRow, collectEvents, clear, placeEventErrors };
}

export async function renderForm(main, ctx, campaignId) {
  const c = await get(`/campaigns/${campaignId}`);
  if (!ctx.canWrite) {
    put(main, h("h1", {}, "Derive a schedule"), h("p", {}, "Deriving a schedule needs an engineer's rights."));
    return;
  }
  const criteria = c.settings.criteria || [];
  const errors = {};
  const target = h("select", { name: "target" }, h("option", { value: "customer" }, "customer: the design customer, all its criteria"), h("option", { value: "envelope" }, "envelope: each criterion's own quantile"));
  errors.target = field("Target", target);
  errors.quantile = field("Quantile", h("input", { name: "quantile", type: "number", step: "any", min: "0", max: "1", placeholder: String(c.settings.design_quantile) }), "default: the campaign's design quantile");
  errors.slopes = field("Basquin slopes", h("input", { name: "slopes", value: "3, 6, 9" }), "matched from the spectra besides the campaign's β");
  errors.name = field("Name", h("input", { name: "name", maxlength: "128" }));
  const weightInputs = criteria.map((cr) => [cr, field(`Weight of ${cr}`, h("input", { name: `weight_${cr}`, type: "number", step: "any", min: "0", placeholder: "1" }))]);
  errors.weights = { input: weightInputs[0]?.[1].input || errors.name.input, error: h("p", { class: "error", role: "alert" }) };
  const events = eventsEditor();
  events.addRow({ name: "smooth", road: "B:1", speed_kmh: 80 });
  events.addRow({ name: "rough", road: "D:1", speed_kmh: 40 });

  const submitError = h("p", { class: "error", role: "alert" });
  const form = h(
    "form",
    { novalidate: true, "aria-labelledby": "schedule-form-title" },
    h("h1", { id: "schedule-form-title" }, `Derive a schedule from campaign ${campaignLabel(c)}`),
    h(
      "p",
      { class: "muted" },
      "Whole laps of the events below that reproduce the campaign's target damage on every criterion and slope, by least squares in log damage. Each event is driven with the campaign's vehicle.",
    ),
    h("fieldset", {}, h("legend", {}, "Target"), errors.target.wrap, errors.quantile.wrap, errors.slopes.wrap, ...weightInputs.map(([, f]) => f.wrap), errors.weights.error, errors.name.wrap),
    events.fieldset,
    h("div", { class: "actions" }, h("button", { class: "primary", type: "submit" }, "Derive schedule")),
    submitError,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const f of Object.values(errors)) showError(f.error, null, f.input);
    showError(submitError, null);
    events.clear();
    const body = { campaign_id: Number(campaignId), target: target.value, events: events.collectEvents() };
    const q = errors.quantile.input.value.trim();
    if (q !== "") body.quantile = Number(q);
    const slopes = errors.slopes.input.value.split(",").map((s) => s.trim()).filter(Boolean);
    body.slopes = slopes.map(Number);
    const weights = {};
    for (const [cr, f] of weightInputs) if (f.input.value.trim() !== "") weights[cr] = Number(f.input.value);
    if (Object.keys(weights).length) body.weights = weights;
    const name = errors.name.input.value.trim();
    if (name) body.name = name;
    const button = form.querySelector('button[type="submit"]');
    button.disabled = true;
    try {
      const created = await post("/schedules", body);
      announce(`Schedule ${created.id} started`);
      ctx.go(`#/schedules/${created.id}`);
    } catch (err) {
      // An event's error beside its field only; the button's line points up to it.
      if (events.placeEventErrors(err)) showError(submitError, { message: "Check the events marked above." });
      else placeErrors(err, errors, submitError);
    } finally {
      button.disabled = false;
    }
  });
  put(main, form);
}

// -- detail -------------------------------------------------------------------------------------
export async function renderDetail(main, ctx, id) {
  const s = await get(`/schedules/${id}`);
  const progress = h("progress", { max: "1", value: String(s.progress), "aria-label": "Schedule progress" });
  const statusEl = h("span", { class: `status ${s.status}` }, s.status);
  const actionError = h("p", { class: "error", role: "alert" });
  const cancel = ctx.canWrite ? h("button", { type: "button", class: "danger" }, "Cancel schedule") : null;
  const results = h("div", { id: "results" });

  const show = (now) => {
    statusEl.textContent = now.status;
    statusEl.className = `status ${now.status}`;
    progress.value = now.progress;
    progress.setAttribute("aria-valuetext", `${Math.round(now.progress * 100)} %`);
    if (cancel) cancel.hidden = !ACTIVE.has(now.status);
    if (now.error) showError(actionError, { message: `The schedule failed: ${now.error}` });
  };
  cancel?.addEventListener("click", async () => {
    showError(actionError, null);
    if (!confirm(`Cancel schedule #${id}?`)) return;
    cancel.disabled = true;
    try {
      await post(`/schedules/${id}/cancel`);
      announce("Cancellation requested");
    } catch (err) {
      showError(actionError, err);
    } finally {
      cancel.disabled = false;
    }
  });
  const eventRows = s.events.map((e) => [e.name, e.road, num(e.speed_kmh), e.payload, e.lap_km === null ? "road length" : num(e.lap_km)]);
  put(
    main,
    h("h1", {}, `Schedule ${label(s)}`),
    h(
      "p",
      {},
      `Target: ${s.target}${s.quantile !== null ? `, quantile ${s.quantile}` : ""}. `,
      s.campaign_id ? h("a", { href: `#/campaigns/${s.campaign_id}` }, `From campaign #${s.campaign_id}.`) : "Its campaign was deleted.",
    ),
    h("section", { class: "panel", "aria-label": "Progress" }, h("div", { class: "row" }, h("span", {}, "Status: ", statusEl)), progress, h("div", { class: "actions" }, cancel), actionError),
    h("details", {}, h("summary", {}, "Events as submitted"), table(null, ["Event", "Road", "Speed (km/h)", "Payload", "km per lap"], eventRows)),
    results,
  );
  show(s);

  const finish = async (now) => {
    if (!main.isConnected) return;
    if (now.status === "succeeded") await renderResults(results, now);
    if (ctx.canWrite) main.append(deleteBlock(ctx, now));
  };
  await followJob(ctx, `/schedules/${id}`, "schedule", s, { show, finish, errorBox: actionError });
}

async function renderResults(el, s) {
  const doc = await get(`/schedules/${s.id}/results`);
  const criteria = doc.criteria;
  const lapRows = doc.events.map((e) => [e.name, e.road, num(e.speed_kmh), e.payload, String(e.repetitions), num(e.lap_km), num(e.repetitions * e.lap_km)]);
  // One column per slope: the campaign's β (exact rainflow) first, then the spectra's slopes.
  const columns = [[`β = ${doc.beta} (exact)`, doc.ratio], ...Object.entries(doc.slopes).filter(([k]) => Number(k) !== doc.beta).map(([k, b]) => [`β = ${k}`, b.ratio])];
  const ratioRows = criteria.map((cr) => [cr, ...columns.map(([, r]) => num(r[cr]))]);
  const damageRows = criteria.map((cr) => [cr, sci(doc.target[cr]), sci(doc.achieved[cr])]);
  put(
    el,
    h("h2", {}, "Schedule"),
    h(
      "p",
      { class: "summary" },
      `${km(doc.test_km)} km of test for ${km(doc.mileage_km)} km of customer use: equivalence ratio `,
      h("strong", { dataset: { equivalenceRatio: String(doc.equivalence_ratio) } }, num(doc.equivalence_ratio)),
      ".",
    ),
    table("Laps of each event", ["Event", "Road", "Speed (km/h)", "Payload", "Laps", "km per lap", "km"], lapRows),
    table("Achieved / target damage per criterion and slope", ["Criterion", ...columns.map(([t]) => t)], ratioRows),
    table(`Target and achieved pseudo-damage (β = ${doc.beta})`, ["Criterion", "Target", "Achieved"], damageRows),
    h(
      "div",
      { class: "actions", role: "group", "aria-label": "Downloads" },
      download(`${API}/schedules/${s.id}/results`, "Schedule (JSON)", `schedule-${s.id}.json`),
      download(`${API}/schedules/${s.id}/report.html`, "Report (HTML)", `schedule-${s.id}-report.html`),
      download(`${API}/schedules/${s.id}/tables.zip`, "Tables (CSV, zip)", `schedule-${s.id}-tables.zip`),
    ),
    plotBlock("Load spectra: target and schedule", `/schedules/${s.id}/plots/spectra`, `schedule-${s.id}-spectra`),
  );
}

function deleteBlock(ctx, s) {
  const error = h("p", { class: "error", role: "alert" });
  const button = h("button", { type: "button", class: "danger" }, "Delete this schedule");
  button.addEventListener("click", async () => {
    if (!confirm(`Delete schedule #${s.id}?`)) return;
    try {
      await del(`/schedules/${s.id}`);
      ctx.go(s.campaign_id ? `#/campaigns/${s.campaign_id}` : "#/campaigns");
    } catch (err) {
      showError(error, err);
    }
  });
  return h("section", {}, h("h2", {}, "Delete"), button, error);
}
