// Road estimations: a list, and one estimation's page: its progress while the workers run it,
// then the road it found (S0, θ, speed, IRI, ISO class, 200 m sections), the PSD against the
// fitted ISO line and the class bands, the profile, downloads, and accepting it as evidence.
import { API, get, getAll, post } from "../api.js";
import { plotBlock } from "../plots.js";
import { announce, download, h, num, put, sci, showError, table, when } from "../ui.js";
import { ESTIMATION_HEADERS, estimationRows } from "./measurements.js";

const ACTIVE = new Set(["queued", "running"]);
const POLL_MS = 400;

export async function renderList(main) {
  const items = await getAll("/estimations");
  put(
    main,
    h("h1", {}, "Road estimations"),
    h("p", {}, "Start an estimation from a recording's page. ", h("a", { href: "#/measurements" }, "Measurements")),
    items.length === 0 ? h("p", { class: "muted" }, "No estimations yet.") : table(null, ESTIMATION_HEADERS, estimationRows(items)),
  );
}

/** The figures an engineer reads, as the page shows them (the test compares with the API). */
export function statistics(e) {
  return [
    ["S0 (m³)", e.s0_m3 === null ? "–" : sci(e.s0_m3, 4)],
    ["θ (–)", e.theta === null ? "no modulation found" : num(e.theta, 4)],
    ["Mean speed (km/h)", e.mean_speed_kmh === null ? "–" : num(e.mean_speed_kmh, 4)],
    ["IRI (m/km)", e.iri_m_per_km === null ? "–" : num(e.iri_m_per_km, 4)],
    ["ISO 8608 class", e.iso_class || "–"],
    ["Length (m)", e.length_m === null ? "–" : num(e.length_m, 5)],
  ];
}

// The vehicle ratios of a calibration, in the order the core reports them.
const PARAMETER_LABELS = {
  ks_over_ms: "ks/ms (1/s²)",
  cs_over_ms: "cs/ms (1/s)",
  mt_over_ms: "mt/ms (–)",
  kt_over_ms: "kt/ms (1/s²)",
};

/** The calibration summary as the page shows it: quantity, nominal, calibrated (the test
 * compares it with the API's `calibration`). A ratio the recording did not determine reads
 * "nominal"; `calibrationNotes` says why. */
export function calibrationRows(c) {
  const rows = c.parameters.map((p) => [
    PARAMETER_LABELS[p.name] || p.name,
    num(p.nominal, 4),
    p.identified ? `${num(p.value, 4)} ± ${num(p.standard_error, 2)}` : "nominal",
  ]);
  rows.push(["Body frequency (Hz)", num(c.body_nominal.body_frequency_hz, 4), num(c.body_calibrated.body_frequency_hz, 4)]);
  rows.push(["Body damping ratio (–)", num(c.body_nominal.body_damping_ratio, 4), num(c.body_calibrated.body_damping_ratio, 4)]);
  return rows;
}

/** One line a parameter: how it was identified, or why it stayed nominal. */
export function calibrationNotes(c) {
  return c.parameters.map((p) => {
    const label = PARAMETER_LABELS[p.name] || p.name;
    return p.identified ? `${label}: identified (${p.source}).` : `${label}: stayed nominal: ${p.source.replace(/^left nominal:\s*/, "")}.`;
  });
}

function calibrationBlock(e) {
  const c = e.calibration;
  const fit = c.fit;
  const white = e.innovation_whiteness || {};
  // The filter's own check of its model: lag-1 autocorrelation of each channel's innovations.
  const rho = Object.keys((white.nominal || {}).channels || {}).map((ch) => {
    const after = white.calibrated?.channels?.[ch];
    return `${ch} ${num(white.nominal.channels[ch].rho1, 3)} → ${after ? num(after.rho1, 3) : "–"}`;
  });
  return h(
    "section",
    { "aria-labelledby": "calibration-title", id: "calibration" },
    h("h3", { id: "calibration-title" }, "Vehicle calibrated from the recording"),
    table("Calibration of the vehicle", ["Quantity", "Nominal", "Calibrated"], calibrationRows(c)),
    h("p", { class: "hint" }, `Body-equation fit over ${num(fit.band_hz[0], 3)}–${num(fit.band_hz[1], 3)} Hz: R² ${num(fit.r_squared, 4)}, instrument ${fit.instrument}; errors are one standard error.`),
    h("ul", { id: "calibration-notes" }, calibrationNotes(c).map((t) => h("li", {}, t))),
    rho.length ? h("p", { class: "hint", id: "calibration-whiteness" }, `Innovation lag-1 autocorrelation, nominal → calibrated car: ${rho.join("; ")}.`) : null,
  );
}

export async function renderDetail(main, ctx, id) {
  let e = await get(`/estimations/${id}`);
  const regions = await getAll("/regions");
  const regionName = Object.fromEntries(regions.map((r) => [r.id, r.name]));
  const mine = ctx.canWrite && (ctx.isAdmin || ctx.me.id === e.owner_id);
  const progress = h("progress", { max: "1", value: String(e.progress), "aria-label": "Estimation progress" });
  const statusEl = h("span", { class: `status ${e.status}` }, e.status);
  const pct = h("span", { class: "muted" });
  const actionError = h("p", { class: "error", role: "alert" });
  // Viewers and other engineers get no buttons at all (not hidden ones).
  const cancel = mine ? h("button", { type: "button", class: "danger" }, "Cancel estimation") : null;
  const results = h("div", { id: "estimation-results" });

  const show = (s) => {
    statusEl.textContent = s.status;
    statusEl.className = `status ${s.status}`;
    progress.value = s.progress;
    progress.setAttribute("aria-valuetext", `${Math.round(s.progress * 100)} %`);
    pct.textContent = `${Math.round(s.progress * 100)} %${s.cancel_requested && ACTIVE.has(s.status) ? ", cancellation requested" : ""}`;
    if (cancel) cancel.hidden = !ACTIVE.has(s.status);
    if (s.error) showError(actionError, { message: `The estimation ${s.status === "cancelled" ? "was cancelled" : "failed"}: ${s.error}` });
  };
  cancel?.addEventListener("click", async () => {
    showError(actionError, null);
    if (!confirm(`Cancel estimation #${id}? It stops, and no parameters will be estimated.`)) return;
    cancel.disabled = true;
    try {
      show(await post(`/estimations/${id}/cancel`));
      announce("Cancellation requested");
    } catch (err) {
      showError(actionError, err);
    } finally {
      cancel.disabled = false;
    }
  });

  const vehicleName = e.vehicle && e.vehicle.name ? e.vehicle.name : "roadload default";
  put(
    main,
    h("h1", {}, `Estimation #${e.id}`),
    h(
      "p",
      {},
      e.measurement_id ? h("a", { href: `#/measurements/${e.measurement_id}` }, `Measurement #${e.measurement_id}`) : "Measurement deleted",
      `; vehicle ${vehicleName}${e.vehicle_id ? ` (#${e.vehicle_id})` : ""}, payload ${e.payload}, ${e.smoother ? "filter and RTS smoother" : "filter only"}${e.calibrate ? ", vehicle calibrated from the recording" : ""}; created ${when(e.created_at)}.`,
    ),
    h(
      "section",
      { class: "panel", "aria-label": "Progress" },
      h("div", { class: "row" }, h("span", {}, "Status: ", statusEl), pct),
      progress,
      h("div", { class: "actions" }, cancel),
      actionError,
    ),
    results,
  );
  show(e);

  if (ACTIVE.has(e.status)) {
    // No event stream for estimations: poll the estimation until it is final.
    let stopped = false;
    ctx.onLeave(() => {
      stopped = true;
    });
    while (!stopped && ACTIVE.has(e.status)) {
      await new Promise((r) => setTimeout(r, POLL_MS));
      if (stopped || !main.isConnected) return;
      try {
        e = await get(`/estimations/${id}`);
      } catch (err) {
        showError(actionError, err);
        return;
      }
      show(e);
    }
    if (stopped) return;
    announce(`Estimation ${e.status}`);
  }
  if (e.status === "succeeded") renderResults(results, e, mine, ctx.isAdmin, regionName);
}

function renderResults(el, e, mine, isAdmin, regionName) {
  const sections = (e.sections || []).map((s) => [String(s.index + 1), `${num(s.start_m, 5)}–${num(s.end_m, 5)}`, sci(s.variance_m2, 3), num(s.iri_m_per_km, 4)]);
  put(
    el,
    h("h2", {}, "Estimated road"),
    h(
      "div",
      { class: "grid" },
      h(
        "div",
        {},
        table("Road statistics (0.05–1 m⁻¹)", ["Quantity", "Value"], statistics(e)),
        evidenceBlock(e, mine, isAdmin, regionName),
        h(
          "div",
          { class: "actions", role: "group", "aria-label": "Download the profile" },
          download(`${API}/estimations/${e.id}/profile?format=csv`, "Profile CSV", `estimation${e.id}.csv`),
          download(`${API}/estimations/${e.id}/profile?format=crg`, "Profile OpenCRG", `estimation${e.id}.crg`),
        ),
      ),
      h(
        "div",
        {},
        sections.length === 0
          ? h("p", { class: "muted" }, "No complete 200 m section.")
          : table("Sections of 200 m", ["Section", "Distance (m)", "Variance (m²)", "IRI (m/km)"], sections),
      ),
    ),
    e.calibration ? calibrationBlock(e) : null,
    // One plot per row: the PSD's legend and its six class bands need the width.
    h(
      "div",
      {},
      plotBlock("PSD against the fitted ISO line and the class bands", `/estimations/${e.id}/plots/psd`, `estimation${e.id}-psd`),
      plotBlock("Estimated profile", `/estimations/${e.id}/plots/profile`, `estimation${e.id}-profile`),
    ),
  );
}

function evidenceBlock(e, mine, isAdmin, regionName) {
  const status = h("p", { class: "ok", role: "status", id: "accept-status" });
  const error = h("p", { class: "error", role: "alert" });
  const said = (x) =>
    x.accepted
      ? `Accepted ${when(x.accepted_at)} by ${x.accepted_by_name} as evidence for region ${x.region_id === null ? "–" : regionName[x.region_id] || `#${x.region_id}`}, road type ${x.road_type || "–"}.`
      : "Not accepted as evidence yet.";
  const state = h("p", { id: "accept-state" }, said(e));
  // For an admin, the way on: the region's page makes the next version from its evidence.
  const onward = h("p", { hidden: !(isAdmin && e.accepted && e.region_id !== null) }, h("a", { href: `#/regions/${e.region_id}` }, "Make a new version of the region from its accepted estimations"));
  const accept = mine && !e.accepted ? h("button", { type: "button", class: "primary" }, "Accept as evidence") : null;
  accept?.addEventListener("click", async () => {
    showError(error, null);
    accept.disabled = true;
    try {
      const done = await confirmed((extra) => post(`/estimations/${e.id}/accept`, extra));
      state.textContent = said(done);
      onward.querySelector("a").href = `#/regions/${done.region_id}`;
      onward.hidden = !(isAdmin && done.region_id !== null);
      status.textContent = "Accepted.";
      accept.remove();
      announce(`Estimation ${e.id} accepted`);
    } catch (err) {
      showError(error, err);
      accept.disabled = false;
    }
  });
  // One upload is one drive: the server un-accepts an earlier estimation of the same upload.
  const rule = accept ? h("p", { class: "hint" }, "One upload is one drive: accepting this estimation replaces any estimation of the same measurement accepted before.") : null;
  // Weak evidence is stored only once confirmed: the server says what would be stored.
  const weak = accept && e.theta === null ? h("p", { class: "hint", id: "accept-weak" }, "No θ modulation was found: you will be asked to confirm, with what would be stored, before it is accepted.") : null;
  return h("section", { "aria-label": "Evidence" }, state, onward, rule, weak, h("div", { class: "actions" }, accept), status, error);
}

/**
 * Send a guarded request; when the server answers that it needs confirmation (weak evidence:
 * no θ modulation, too few drives), show its words — what would be stored — in a confirm
 * dialog and send it again with confirm: true if the user agrees. `send(extra)` posts the
 * body merged with `extra`. Declining throws an error saying nothing was stored.
 */
export async function confirmed(send) {
  try {
    return await send(undefined);
  } catch (err) {
    if (!err.confirmRequired) throw err;
    if (!confirm(`${err.message}.\n\nStore it anyway?`)) {
      throw new Error("Not confirmed: nothing was stored.");
    }
    return send({ confirm: true });
  }
}
