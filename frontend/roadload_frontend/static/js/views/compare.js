// Compare: campaigns against a reference's design quantile; the overlaid quantile plots, the
// fatigue-life plot with the target line (paper figures 6 and 7) and the life table.
import { getAll, get, post } from "../api.js";
import { plotBlock } from "../plots.js";
import { field, h, km, put, sci, showError, table, when } from "../ui.js";
import { CRITERIA, campaignLabel, placeErrors } from "./campaigns.js";

export async function renderCompare(main, ctx) {
  const [comparisons, campaigns] = await Promise.all([
    get("/comparisons", { limit: 50 }),
    getAll("/campaigns", { status: "succeeded" }),
  ]);
  put(main, h("h1", {}, "Compare campaigns"));
  if (ctx.canWrite) main.append(compareForm(ctx, campaigns));
  main.append(
    h("h2", {}, "Earlier comparisons"),
    comparisons.items.length === 0
      ? h("p", { class: "muted" }, "None yet.")
      : table(
          null,
          ["Comparison", "Campaigns", "Reference", "Criterion", "Design quantile", "Created"],
          comparisons.items.map((c) => [
            h("a", { href: `#/compare/${c.id}` }, `#${c.id}`),
            c.campaign_ids.map((i) => `#${i}`).join(", "),
            `#${c.reference_campaign_id}`,
            c.criterion,
            String(c.design_quantile),
            when(c.created_at),
          ]),
        ),
  );
}

function compareForm(ctx, campaigns) {
  if (campaigns.length === 0) {
    return h("p", { class: "muted" }, "No finished campaign to compare yet: run one from Campaigns.");
  }
  const picks = h(
    "fieldset",
    {},
    h("legend", {}, "Campaigns"),
    campaigns.map((c) => {
      const id = `pick-${c.id}`;
      return h(
        "div",
        {},
        h("input", { type: "checkbox", id, name: "campaign_ids", value: c.id }),
        " ",
        h("label", { for: id }, `${campaignLabel(c)} (region ${c.region}, seed ${c.seed})`),
      );
    }),
  );
  const refSel = h("select", { name: "reference_campaign_id" });
  const ref = field("Reference (sets the target)", refSel);
  const crit = field("Criterion", h("select", { name: "criterion" }, CRITERIA.map(([v, t]) => h("option", { value: v }, `${v} (${t})`))));
  const dq = field("Design quantile", h("input", { name: "design_quantile", type: "number", step: "any", value: "0.99" }), "of the reference population");
  const pickError = h("p", { class: "error", role: "alert" });
  const fields = { campaign_ids: { input: picks, error: pickError }, reference_campaign_id: ref, criterion: crit, design_quantile: dq };
  const refresh = () => {
    const chosen = [...picks.querySelectorAll("input:checked")].map((i) => Number(i.value));
    const keep = refSel.value;
    put(
      refSel,
      campaigns.filter((c) => chosen.includes(c.id)).map((c) => h("option", { value: c.id }, campaignLabel(c))),
    );
    if (chosen.includes(Number(keep))) refSel.value = keep;
  };
  picks.addEventListener("change", refresh);
  const error = h("p", { class: "error", role: "alert" });
  const form = h(
    "form",
    { class: "panel", novalidate: true, "aria-label": "New comparison" },
    picks,
    pickError,
    h("div", { class: "row" }, ref.wrap, crit.wrap, dq.wrap),
    h("button", { class: "primary", type: "submit" }, "Compare"),
    error,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const f of Object.values(fields)) showError(f.error, null);
    showError(error, null);
    const ids = [...picks.querySelectorAll("input:checked")].map((i) => Number(i.value));
    if (ids.length === 0) return showError(pickError, { message: "Pick at least one campaign." });
    try {
      const made = await post("/comparisons", {
        campaign_ids: ids,
        reference_campaign_id: Number(refSel.value),
        criterion: crit.input.value,
        design_quantile: Number(dq.input.value),
      });
      ctx.go(`#/compare/${made.id}`);
    } catch (err) {
      placeErrors(err, fields, error);
    }
  });
  return form;
}

export async function renderComparison(main, ctx, id) {
  const c = await get(`/comparisons/${id}`);
  const r = c.result;
  const pct = (k) => `${Math.round(Number(k) * 1000) / 10} %`;
  const ref = r.tables.find((t) => t.name === r.reference);
  put(
    main,
    h("h1", {}, `Comparison #${c.id}: ${r.criterion}`),
    h(
      "p",
      {},
      `Target: D(${r.design_quantile}) of ${ref ? ref.label : `#${c.reference_campaign_id}`} = ${sci(r.target_damage)} at ${km(r.mileage_km)} km. `,
      h("a", { href: "#/compare" }, "Back to comparisons"),
    ),
    table(
      "Mean fatigue life (km) of the customers at each population quantile",
      ["Campaign", ...r.quantiles.map(pct), `Design life at ${pct(r.design_quantile)} (interval)`],
      r.tables.map((t) => [
        h("a", { href: `#/campaigns/${t.campaign_id}` }, t.label),
        ...r.quantiles.map((q) => km(t.life_km[q])),
        `${km(t.design_life_km.estimate)} (${km(t.design_life_km.low)} … ${km(t.design_life_km.high)})`,
      ]),
    ),
    table(
      "Pseudo-damage at each population quantile",
      ["Campaign", ...r.quantiles.map(pct)],
      r.tables.map((t) => [t.label, ...r.quantiles.map((q) => sci(t.damage[q]))]),
    ),
    h(
      "div",
      { class: "grid" },
      plotBlock("Population quantiles (fig. 6)", `/comparisons/${c.id}/plots/quantile`, `comparison-${c.id}-quantile`),
      plotBlock("Mean fatigue life (fig. 7)", `/comparisons/${c.id}/plots/life`, `comparison-${c.id}-life`),
    ),
  );
}
