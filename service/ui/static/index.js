/* /ui/: the jobs (newest first, live), the shapes, and the service's state from /metrics. */
"use strict";

(() => {
  const { api, el, $, fmt } = GB;

  function metricValue(samples, name, labels = {}) {
    const hits = samples.filter((s) => s.name === name
      && Object.entries(labels).every(([k, v]) => s.labels[k] === v));
    return hits.length ? hits.reduce((t, s) => t + s.value, 0) : null;
  }

  async function renderState() {
    let ready;
    try {
      ready = await api("/readyz");
    } catch (err) {
      ready = err.body || { ready: false, sampler: "?", detail: err.message };
    }
    const samples = GB.parseMetrics(await api("/metrics", { text: true, accept: "text/plain" }));
    const v = (name, labels) => metricValue(samples, name, labels);
    const byStatus = (code) => samples.filter((s) => s.name
      === "graspbandit_request_duration_seconds_count" && s.labels.status === code)
      .reduce((t, s) => t + s.value, 0);
    const util = v("graspbandit_pool_utilisation");
    const rows = [
      ["sampler", "state-sampler", `${ready.sampler}${ready.ready ? "" : " (" + (ready.detail
        || "not ready") + ")"}`],
      ["pool workers", "state-pool-size", fmt.int(v("graspbandit_pool_size"))],
      ["pool utilisation", "state-utilisation",
        util === null || Number.isNaN(util) ? "not measured" : fmt.p(util)],
      ["jobs running", "state-running", fmt.int(v("graspbandit_jobs_running"))],
      ["jobs queued", "state-queued", fmt.int(v("graspbandit_jobs_queued"))],
      ["samples per second", "state-rate",
        fmt.int(Math.round(v("graspbandit_samples_per_second") || 0))],
      ["jobs accepted", "state-submitted", fmt.int(v("graspbandit_jobs_submitted_total"))],
      ["refused late (503)", "state-rejected-late",
        fmt.int(v("graspbandit_jobs_rejected_late_total"))],
      ["503 saturated / 429 per key", "state-rejected",
        `${fmt.int(byStatus("503"))} / ${fmt.int(byStatus("429"))}`],
    ];
    $("#state").replaceChildren(...rows.flatMap(([k, id, val]) =>
      [el("dt", {}, k), el("dd", { id }, val)]));
  }

  async function renderJobs() {
    const out = await api("/v1/jobs?limit=50");
    const body = $("#jobs tbody");
    body.replaceChildren(...out.items.map((j) => el("tr", { "data-job": j.id },
      el("td", {}, GB.jobLink(j.id)),
      el("td", {}, GB.statusBadge(j.status)),
      el("td", {}, GB.shapeLink(j.shape_id)),
      el("td", { class: "num" }, fmt.int(j.samples)),
      el("td", { class: "num" }, j.best ? `${fmt.q(j.best.mean)} (#${j.best.index})` : "–"),
      el("td", {}, j.stop_reason || "–"),
      el("td", { class: "num" }, fmt.s(j.elapsed_s)),
      el("td", {}, fmt.time(j.created_at)))));
    $("#jobs-empty").hidden = out.items.length > 0;
  }

  async function renderShapes() {
    const out = await api("/v1/shapes?limit=50");
    $("#shapes tbody").replaceChildren(...out.items.map((s) => el("tr", { "data-shape": s.id },
      el("td", {}, GB.shapeLink(s.id)),
      el("td", {}, `${s.workspace.size[0]}×${s.workspace.size[1]}`),
      el("td", { class: "num" }, fmt.int(s.training_points)),
      el("td", { class: "num" }, s.gp.lengthscale.toFixed(4)),
      el("td", { class: "num" }, `(${s.center_of_mass[0].toFixed(3)}, `
        + `${s.center_of_mass[1].toFixed(3)})`),
      el("td", {}, fmt.time(s.created_at)))));
    $("#shapes-empty").hidden = out.items.length > 0;
  }

  GB.start(async () => {
    GB.every(1500, renderJobs);
    GB.every(2000, renderState);
    GB.every(5000, renderShapes);
  });
})();
