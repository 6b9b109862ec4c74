// Help: the method in one screen (METHOD.md, Fauriat et al. 2015), linked from every result.
import { h, put } from "../ui.js";

/** A "what do these numbers mean?" link to the help page, at a result. */
export function helpLink(anchor = "", text = "How these numbers are made") {
  return h("a", { class: "help-link", href: `#/help${anchor ? `/${anchor}` : ""}` }, text);
}

/** The definition of pseudo-damage, as shown beside every damage table and plot. */
export function damageDefinition(beta, unit) {
  return h(
    "p",
    { class: "explain" },
    h("strong", {}, "Pseudo-damage"),
    ` D = Σ n·Δ^β over the rainflow cycles of the criterion's signal (Δ: range of a cycle, n: its count), β = ${beta}, in ${unit || "the signal's unit to the β"}, extrapolated to the target mileage. It ranks loads and sets targets; only ratios of it mean something, not its value. `,
    helpLink("damage"),
  );
}

const TERMS = [
  ["damage", "Pseudo-damage D", "Σ n·Δ^β of the rainflow ranges Δ of a criterion's signal (Basquin exponent β, usually 6), scaled to the target mileage. Its unit is the signal's to the β — (m/s²)^β for accelerations, m^β for suspension travel, N^β for forces — and only its ratios are meaningful: D twice as large means half the life, whatever the part."],
  ["simulated", "Simulated customer (N of them)", "One set of roads: in each of the 15 life situations (5 road types × 3 payloads), an ISO 8608 road of length L with S0, θ and a mean speed drawn from the region's dataset, driven by the quarter car. The drill-down lists these simulated profiles, one row per customer and situation."],
  ["virtual", "Virtual customer (M of them)", "A usage — the share of each life situation in the target mileage — drawn from the region's survey, applied to one simulated customer's damages. The population quantiles are quantiles of the M virtual customers' damages."],
  ["quantile", "Design quantile D(q*)", "The damage exceeded by a share 1 − q* of the population (q* = 0.99: the 1 % most severe customers). Its interval is a bootstrap of the simulated and virtual customers, at the confidence level of the settings."],
  ["life", "Mean fatigue life M_fl(q)", "R_t / D(q) · mileage, km: how far the customer at quantile q drives before reaching the target damage R_t. Against the campaign's own target R_t = D(q*), its design customer lives exactly the target mileage; against a reference campaign's, the lives of both are on one scale."],
  ["ratio", "Life ratio to the reference", "M_fl(q*) / M_fl,ref(q*) = D_ref(q*) / D(q*). In the paper, region B's 99 % customer lives about 1 % of region A's. The interval is a paired bootstrap when both campaigns share seed and sizes (common random numbers), which resolves small vehicle changes."],
];

export async function renderHelp(main, ctx, anchor) {
  put(
    main,
    h(
      "article",
      { class: "help" },
      h("h1", {}, "How roadload computes its results"),
      h(
        "p",
        {},
        "A region's roads (S0, θ, speeds per road type) and its customers' usage (shares of the life situations) are drawn to make a population of virtual customers; each drives the quarter car over generated ISO 8608 roads, and each load criterion's rainflow cycles give a pseudo-damage. The population's quantiles, and the fatigue life they imply against a target damage, are the results (Fauriat et al., 2015; METHOD.md).",
      ),
      h(
        "dl",
        {},
        TERMS.map(([id, term, text]) => [h("dt", { id: `help-${id}` }, term), h("dd", {}, text)]),
      ),
      h("p", {}, h("a", { href: "#/campaigns" }, "Back to campaigns")),
    ),
  );
  if (anchor) document.getElementById(`help-${anchor}`)?.scrollIntoView();
}
