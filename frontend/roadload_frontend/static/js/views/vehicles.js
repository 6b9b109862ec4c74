// Vehicles: the quarter cars campaigns can use; create one, or duplicate one and change it.
import { getAll, post } from "../api.js";
import { announce, field, h, num, put, showError, table } from "../ui.js";
import { placeErrors } from "./campaigns.js";

// [key, label] of the vehicle.json parameters (sprung masses are per payload).
const PARAMS = [
  ["unsprung_mass_kg", "Unsprung mass (kg)"],
  ["suspension_stiffness_n_per_m", "Suspension stiffness (N/m)"],
  ["suspension_damping_ns_per_m", "Suspension damping (N·s/m)"],
  ["tyre_stiffness_n_per_m", "Tyre stiffness (N/m)"],
];
const PAYLOADS = ["0%", "50%", "100%"];
const DEFAULTS = {
  name: "",
  sprung_mass_kg: { "0%": 380, "50%": 420, "100%": 460 },
  unsprung_mass_kg: 40,
  suspension_stiffness_n_per_m: 22000,
  suspension_damping_ns_per_m: 1500,
  tyre_stiffness_n_per_m: 200000,
};

export async function render(main, ctx) {
  const vehicles = await getAll("/vehicles");
  const formSlot = h("div");
  const rows = vehicles.map((v) => [
    `${v.name} (#${v.id})`,
    PAYLOADS.map((p) => num(v.sprung_mass_kg[p])).join(" / "),
    ...PARAMS.map(([k]) => num(v[k], 6)),
    v.shared ? "shared" : v.owner_name,
    ctx.canWrite
      ? h("button", { type: "button", onclick: () => put(formSlot, vehicleForm(ctx, { ...v, name: `${v.name} copy` }, `Duplicate of ${v.name}`)) }, "Duplicate and modify")
      : "",
  ]);
  put(
    main,
    h("h1", {}, "Vehicles"),
    table(null, ["Vehicle", "Sprung mass 0/50/100 % (kg)", ...PARAMS.map(([, l]) => l), "Owner", ctx.canWrite ? "Action" : ""], rows),
    ctx.canWrite ? h("p", {}, h("button", { type: "button", onclick: () => put(formSlot, vehicleForm(ctx, DEFAULTS, "New vehicle")) }, "New vehicle")) : null,
    formSlot,
  );
}

function vehicleForm(ctx, base, title) {
  const fields = {};
  const numberField = (key, labelText, value) => {
    const f = field(labelText, h("input", { name: key, type: "number", step: "any", value: String(value) }));
    fields[key] = f;
    return f.wrap;
  };
  const name = field("Name", h("input", { name: "name", required: true, maxlength: 128, value: base.name }));
  fields.name = name;
  const masses = PAYLOADS.map((p) => numberField(`sprung_${p}`, `Sprung mass at payload ${p} (kg)`, base.sprung_mass_kg[p]));
  fields.sprung_mass_kg = fields["sprung_0%"];
  const tyre = numberField("tyre_stiffness_n_per_m", "Tyre stiffness (N/m)", base.tyre_stiffness_n_per_m);
  const scale = h("button", { type: "button" }, "Tyre stiffness × 1.25");
  scale.addEventListener("click", () => {
    const input = fields.tyre_stiffness_n_per_m.input;
    input.value = String(Number((Number(input.value) * 1.25).toPrecision(12)));
  });
  const error = h("p", { class: "error", role: "alert" });
  const form = h(
    "form",
    { class: "panel", novalidate: true, "aria-labelledby": "vehicle-form-title" },
    h("h2", { id: "vehicle-form-title" }, title),
    h(
      "div",
      { class: "fields" },
      name.wrap,
      masses,
      PARAMS.filter(([k]) => k !== "tyre_stiffness_n_per_m").map(([k, l]) => numberField(k, l, base[k])),
      tyre,
    ),
    h("div", { class: "actions" }, scale, h("button", { class: "primary", type: "submit" }, "Save vehicle")),
    error,
  );
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    for (const f of Object.values(fields)) showError(f.error, null, f.input);
    showError(error, null);
    const body = {
      name: name.input.value.trim(),
      sprung_mass_kg: Object.fromEntries(PAYLOADS.map((p) => [p, Number(fields[`sprung_${p}`].input.value)])),
    };
    for (const [k] of PARAMS) body[k] = Number(fields[k].input.value);
    try {
      const made = await post("/vehicles", body);
      announce(`Vehicle ${made.name} saved`);
      await render(document.getElementById("main"), ctx);
    } catch (err) {
      placeErrors(err, fields, error);
    }
  });
  setTimeout(() => name.input.focus());
  return form;
}
