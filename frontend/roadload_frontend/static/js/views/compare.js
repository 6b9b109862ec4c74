// Compare: campaigns against a reference's design quantile; the overlaid quantile plots, the
// fatigue-life plot with the target line (paper figures 6 and 7) and the life table.
import { getAll, get, post } from "../api.js";
import { campaignColour, plotBlock, swatch } from "../plots.js";
import { field, h, km, percent, put, sci, showError, table, when } from "../ui.js";
import { CRITERIA, campaignLabel, damageUnit, placeErrors } from "./campaigns.js";
import { damageDefinition, helpLink } from "./help.js";

/** A compared campaign's name with its colour, as its traces have it. */
function named(id, text, href) {
  return h("span", {}, swatch(campaignColour(id)), href ? h("a", { href }, text) : text);
}

/** The design customer's life over the reference's, with its interval (older comparisons stored only D(q*) / R_t). */
function lifeRatio(t) {
  if (t.life_ratio) return t.life_ratio;
  const r = t.design_ratio;
  return { estimate: 1 / r.estimate, low: 1 / r.high, high: 1 / r.low, confidence_level: r.confidence_level };
}

export async function renderCompare(main, ctx, query) {
  const [comparisons, campaigns] = await Promise.all([
    get("/comparisons", { limit: 50 }),
    getAll("/campaigns", { status: "succeeded" }),
  ]);
  // "#/compare?ids=3,5&reference=3": campaigns selected in the list or from a campaign's page.
  const params = new URLSearchParams(query || "");
  const preset = (params.get("ids") || "").split(",").filter(Boolean).map(Number);
  const presetRef = Number(params.get("reference")) || preset[0];
  put(main, h("h1", {}, "Compare campaigns"));
  if (ctx.canWrite) main.append(compareForm(ctx, campaigns, preset, presetRef));
  main.append(
    h("h2", {}, "Earlier comparisons"),
    comparisons.items.length === 0
      ? h("p", { class: "muted" }, "None yet.")
      : table(
          null,
          ["Comparison", "Campaigns", "Reference", "Criterion", "Design quantile", "Created"],
          comparisons.items.map((c) => [
            h("a", { href: `#/compare/${c.id}` }, `#${c.id}`),
            // The names the comparison stored (a campaign renamed or deleted since keeps its old one).
            h("span", {}, comparedNames(c).map(([id, text], i) => [i ? ", " : "", named(id, text)])),
            named(c.reference_campaign_id, (comparedNames(c).find(([id]) => id === c.reference_campaign_id) || [0, `#${c.reference_campaign_id}`])[1]),
            c.criterion,
            String(c.design_quantile),
            when(c.created_at),
          ]),
        ),
  );
}

function comparedNames(c) {
  const tables = (c.result && c.result.tables) || [];
  return c.campaign_ids.map((id) => [id, (tables.find((t) => t.campaign_id === id) || {}).label || `#${id}`]);
}

function compareForm(ctx, campaigns, preset = [], presetRef = undefined) {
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
        h("input", { type: "checkbox", id, name: "campaign_ids", value: c.id, checked: preset.includes(c.id) }),
        " ",
        h("label", { for: id }, swatch(campaignColour(c.id)), `${campaignLabel(c)} (region ${c.region}, seed ${c.seed})`),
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
  refresh();
  if (presetRef && preset.includes(presetRef)) refSel.value = String(presetRef);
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
  const refName = ref ? ref.label : `#${c.reference_campaign_id}`;
  const first = await get(`/campaigns/${r.tables[0].campaign_id}`).catch(() => null);
  const beta = first ? first.settings.basquin_beta : null;
  const level = Math.round(lifeRatio(r.tables[0]).confidence_level * 100);
  put(
    main,
    h("h1", {}, `Comparison #${c.id}: ${r.criterion}`),
    h(
      "p",
      {},
      `Target: D(${r.design_quantile}) of ${refName} = ${sci(r.target_damage)}${beta === null ? "" : ` ${damageUnit(r.criterion, beta)}`} at ${km(r.mileage_km)} km. `,
      h("a", { href: "#/compare" }, "Back to comparisons"),
      " ", h("a", { class: "button", href: `/api/v1/comparisons/${c.id}/report.html`, download: `comparison-${c.id}-report.html` }, "Download report (HTML, prints to PDF)"),
    ),
    table(
      "Mean fatigue life (km) of the customers at each population quantile",
      [
        "Campaign",
        ...r.quantiles.map(pct),
        `Design life at ${pct(r.design_quantile)} (${level} % interval)`,
        `Life ratio to ${refName} (${level} % interval)`,
      ],
      r.tables.map((t) => {
        const ratio = lifeRatio(t);
        return [
          named(t.campaign_id, t.label, `#/campaigns/${t.campaign_id}`),
          ...r.quantiles.map((q) => km(t.life_km[q])),
          `${km(t.design_life_km.estimate)} (${km(t.design_life_km.low)} … ${km(t.design_life_km.high)})`,
          t.name === r.reference
            ? "1 (reference)"
            : `${percent(ratio.estimate)} (${percent(ratio.low)} … ${percent(ratio.high)})${t.paired ? ", paired" : ""}`,
        ];
      }),
    ),
    h(
      "p",
      { class: "explain" },
      `M_fl(q) = R_t / D(q) · ${km(r.mileage_km)} km, R_t the reference's D(${r.design_quantile}). The life ratio is M_fl(q*) / M_fl,ref(q*); its interval is a bootstrap of both populations, paired (common random numbers) when the campaigns share seed and sizes. `,
      helpLink("ratio"),
    ),
    beta === null ? null : damageDefinition(beta, damageUnit(r.criterion, beta)),
    table(
      "Pseudo-damage at each population quantile",
      ["Campaign", ...r.quantiles.map(pct)],
      r.tables.map((t) => [named(t.campaign_id, t.label), ...r.quantiles.map((q) => sci(t.damage[q]))]),
    ),
    h(
      "div",
      { class: "grid" },
      plotBlock("Population quantiles (fig. 6)", `/comparisons/${c.id}/plots/quantile`, `comparison-${c.id}-quantile`),
      plotBlock("Mean fatigue life (fig. 7)", `/comparisons/${c.id}/plots/life`, `comparison-${c.id}-life`),
    ),
  );
}
