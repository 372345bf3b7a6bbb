/* /ui/shapes/{id}: the GPIS picture, the fitted parameters and the jobs run on the shape. */
"use strict";

(() => {
  const { api, el, $, fmt } = GB;
  const shapeId = decodeURIComponent(location.pathname.split("/").filter(Boolean)[2] || "");
  const enc = encodeURIComponent;

  function params(s) {
    const m = s.gp.mean || {};
    const meanText = m.kind === "radial"
      ? `radial: centre (${m.center[0].toFixed(4)}, ${m.center[1].toFixed(4)}) m, `
        + `radius ${m.radius.toFixed(4)} m`
      : m.kind === "constant" ? `constant ${m.value}` : m.kind || "–";
    const rows = [
      ["prior mean", meanText],
      ["signal variance s2", `${s.gp.variance.toExponential(3)} m²`],
      ["lengthscale l", `${s.gp.lengthscale.toFixed(4)} m`],
      ["noise floor", `${s.gp.noise_floor.toExponential(3)} m²`],
      ["centre of mass", `(${s.center_of_mass[0].toFixed(4)}, ${s.center_of_mass[1].toFixed(4)}) m`],
      ["torque scale ρ", `${s.torque_scale.toFixed(4)} m`],
      ["workspace", `${s.workspace.size[0]}×${s.workspace.size[1]} cells of `
        + `${+s.workspace.resolution.toPrecision(6)} m, origin `
        + `(${s.workspace.origin.map((v) => +v.toPrecision(6)).join(", ")}) m`],
      ["training points", fmt.int(s.training_points)],
      ["log marginal likelihood", s.log_marginal_likelihood === null
        || s.log_marginal_likelihood === undefined ? "–" : s.log_marginal_likelihood.toFixed(2)],
      ["fit time", fmt.s(s.fit_seconds)],
    ];
    $("#params").replaceChildren(...rows.flatMap(([k, v]) => [el("dt", {}, k), el("dd", {}, v)]));
  }

  async function jobsOnShape() {
    const found = [];
    let cursor = null;
    for (let page = 0; page < 10; page++) {
      const out = await api("/v1/jobs?limit=100" + (cursor ? "&cursor=" + enc(cursor) : ""));
      found.push(...out.items.filter((j) => j.shape_id === shapeId));
      cursor = out.next_cursor;
      if (!cursor) break;
    }
    $("#shape-jobs tbody").replaceChildren(...found.map((j) => el("tr", { "data-job": j.id },
      el("td", {}, GB.jobLink(j.id)), el("td", {}, GB.statusBadge(j.status)),
      el("td", { class: "num" }, fmt.int(j.samples)),
      el("td", { class: "num" }, j.best ? `${fmt.q(j.best.mean)} (#${j.best.index})` : "–"),
      el("td", {}, j.stop_reason || "–"), el("td", {}, fmt.time(j.created_at)))));
    $("#shape-jobs-empty").hidden = found.length > 0;
  }

  GB.start(async () => {
    let shape;
    try {
      shape = await api(`/v1/shapes/${enc(shapeId)}`);
    } catch (err) {
      if (err.status === 404 || err.status === 422) { GB.notFound("Shape", shapeId, err); return; }
      throw err;
    }
    document.title = `Shape ${shape.id} – graspbandit`;
    $("#shape-id").textContent = shape.id;
    params(shape);
    const field = await api(`/v1/shapes/${enc(shapeId)}/field`);
    GPIS.draw($("#picture"), field);
    GB.every(3000, jobsOnShape);
  });
})();
