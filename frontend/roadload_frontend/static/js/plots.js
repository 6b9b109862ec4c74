// Plotly figures as the API builds them (GET …/plots/…): the server owns the content, the
// dashboard draws them and offers their data and a PNG.
import { get } from "./api.js";
import { h, put, showError } from "./ui.js";

const CONFIG = {
  responsive: true,
  displaylogo: false,
  // The PNG button below does what the mode bar's camera does, reachable by keyboard.
  modeBarButtonsToRemove: ["toImage", "sendDataToCloud"],
};

/**
 * Campaign colours: the server's palette (roadload_service.campaigns.plots.CAMPAIGN_PALETTE),
 * indexed by campaign id, so a campaign has one colour in every plot, table and page.
 */
export const CAMPAIGN_PALETTE = ["#0072b2", "#d55e00", "#009e73", "#cc79a7", "#e69f00", "#56b4e9", "#7a5195", "#6b4f1d"];

export function campaignColour(id) {
  return CAMPAIGN_PALETTE[Number(id) % CAMPAIGN_PALETTE.length];
}

/** A campaign's colour key beside its name in a table or list (decorative: the name says it). */
export function swatch(colour) {
  return h("span", { class: "swatch", "aria-hidden": "true", style: `background:${colour}`, dataset: { colour } });
}

/**
 * Axis defaults for every figure, whoever built it: powers of ten on numeric ticks ("10¹²",
 * never Plotly's SI "1T" or "100B") and margins that grow to fit axis titles instead of
 * cutting them. An axis that sets either itself keeps its own.
 */
export function withAxisDefaults(layout) {
  const out = { ...layout };
  for (const [key, axis] of Object.entries(layout)) {
    if (!/^[xy]axis\d*$/.test(key) || axis === null || typeof axis !== "object") continue;
    out[key] = { exponentformat: "power", automargin: true, ...axis };
  }
  for (const key of ["xaxis", "yaxis"]) if (!(key in out)) out[key] = { exponentformat: "power", automargin: true };
  return out;
}

function plotly() {
  // Loaded by a classic <script defer> before this module runs; check rather than assume.
  if (!window.Plotly) throw new Error("plotly.js did not load");
  return window.Plotly;
}

/**
 * WebGL traces drawn as SVG ones. The API sends `scattergl` for long lines (the estimated
 * profile, already reduced to at most a few thousand points); without WebGL (no GPU, remote
 * desktops, headless browsers) Plotly draws nothing but a notice. SVG copes with that many
 * points, and keeps the trace in the page's DOM for assistive tools and the PNG export.
 */
export function withoutWebGL(data) {
  return data.map((trace) => (trace.type === "scattergl" ? { ...trace, type: "scatter" } : trace));
}

/**
 * A titled block that fetches `path` (a figure endpoint) and draws it.
 * `filename` names the PNG; `apiHref` offers the figure's JSON as a download.
 */
export function plotBlock(title, path, filename) {
  // role=figure, not img: the plot holds Plotly's mode-bar buttons, which must stay reachable.
  const graph = h("div", { class: "plot", role: "figure", "aria-label": title, dataset: { figure: path } });
  const error = h("p", { class: "error", role: "alert" });
  const png = h("button", { type: "button", disabled: true }, "Download PNG");
  const json = h("a", { class: "button", href: `/api/v1${path}`, download: `${filename}.json` }, "Figure JSON");
  const block = h("section", { class: "plot-block" }, h("h3", {}, title), graph, h("div", { class: "row" }, png, json), error);
  png.addEventListener("click", () =>
    plotly().downloadImage(graph, { format: "png", filename, width: 1200, height: 700 }),
  );
  get(path)
    .then(async (fig) => {
      // The block may still be on its way into the page; if it never arrives, the user has
      // moved on to another page and there is nothing to draw.
      for (let waited = 0; !graph.isConnected; waited += 50) {
        if (waited > 5000) return;
        await new Promise((r) => setTimeout(r, 50));
      }
      const layout = withAxisDefaults(fig.layout);
      await plotly().newPlot(graph, withoutWebGL(fig.data), { ...layout, autosize: true, margin: { b: 110, ...(layout.margin || {}) } }, CONFIG);
      graph.dataset.traces = String(fig.data.length);
      png.disabled = false;
    })
    .catch((err) => {
      put(graph);
      showError(error, err);
    });
  return block;
}
