/* /ui/jobs/{id}: one job, live. Reads GET /v1/jobs/{id}, its event stream
 * (/v1/jobs/{id}/events), its arms (/v1/jobs/{id}/arms?lines=true) and its shape's field. */
"use strict";

(() => {
  const { api, stream, el, $, fmt } = GB;
  const TERMINAL = ["done", "failed", "cancelled"];
  const jobId = decodeURIComponent(location.pathname.split("/").filter(Boolean)[2] || "");
  const enc = encodeURIComponent;
  const state = { job: null, arms: [], history: [], pic: null, groups: new Map(), table: null,
    armsAt: 0, armsBusy: null, pfc: false };

  const pfcOf = (arm) => (arm && arm.p_force_closure !== undefined ? arm.p_force_closure : null);

  // What a job treats as uncertain besides the shape: its resolved settings (SPEC §3).
  const mm = (m) => `${(1000 * m).toFixed(1)} mm`;
  const deg = (r) => `${(180 * r / Math.PI).toFixed(1)}°`;
  function frictionText(f) {
    if (typeof f === "number") return `friction ${f} (fixed)`;
    if (!f) return "friction –";
    if (f.kind === "uniform") return `friction U[${f.low}, ${f.high}]`;
    return `friction N(${f.mean}, ${f.std}) on [${f.low}, ${f.max}]`;
  }
  function uncertaintyText(s) {
    if (!s) return "–";
    const parts = [frictionText(s.friction)];
    const p = s.pose_uncertainty, f = s.finger_noise;
    if (p) parts.push(`pose σ ${mm(p.translation_std)}, ${deg(p.rotation_std)}`);
    if (f) parts.push(`fingers σ ${mm(f.lateral_std)} lateral, ${mm(f.approach_std)} approach`);
    if (p || f) parts.push(`${s.perturbation_draws} perturbed copies per grasp`);
    return parts.join("; ");
  }

  function renderHeader(j) {
    $("#job-id").textContent = j.id;
    $("#job-status").replaceChildren(GB.statusBadge(j.status));
    const s = $("#job-samples");
    s.textContent = fmt.int(j.samples);
    s.dataset.value = j.samples;
    $("#job-elapsed").textContent = fmt.s(j.elapsed_s);
    $("#job-active").textContent = j.active === null || j.active === undefined ? "–" : j.active;
    $("#job-policy").textContent = (j.settings && j.settings.policy) || "–";
    $("#job-setup").textContent = (j.settings && j.settings.setup) || "–";
    $("#job-uncertainty").textContent = uncertaintyText(j.settings);
    $("#job-shape").replaceChildren(GB.shapeLink(j.shape_id));
    const running = TERMINAL.includes(j.status) ? "–" : "– (still running)";
    $("#job-stop").textContent = j.stop_reason || running;
  }

  function bestLine(best) {
    const parts = [el("strong", { id: "best-index", "data-index": best.index }, `#${best.index}`),
      `  E[Q] = `, el("span", { id: "best-mean" }, fmt.q(best.mean)),
      `, interval `, el("span", { id: "best-ci" }, fmt.ci(best.ci)),
      `, ${fmt.int(best.pulls)} pulls`];
    const p = pfcOf(best);
    if (p !== null) parts.push(", P(force closure) ", el("span", { id: "best-pfc" }, fmt.p(p)));
    return parts;
  }

  function renderBest(j) {
    const box = $("#best");
    if (!j.best) { box.replaceChildren("no recommendation yet"); return; }
    box.replaceChildren(...bestLine(j.best));
  }

  function renderFinal(j) {
    const box = $("#final");
    if (!TERMINAL.includes(j.status)) { box.hidden = true; return; }
    box.hidden = false;
    box.dataset.status = j.status;
    const head = el("h2", {}, j.status === "done" ? "Final answer" : `Job ${j.status}`);
    const body = j.best
      ? el("p", {}, "Best grasp ", ...bestLine(j.best))
      : el("p", {}, "No recommendation.");
    for (const n of body.querySelectorAll("[id]")) n.id = "final-" + n.id;
    box.replaceChildren(head, body,
      el("p", {}, "Stop reason: ", el("strong", { id: "final-stop" }, j.stop_reason || "–"),
        ` after ${fmt.int(j.samples)} samples in ${fmt.s(j.elapsed_s)}`),
      j.error ? el("p", { class: "error" }, j.error) : "");
  }

  function drawGrasps() {
    const pic = state.pic;
    if (!pic || !state.arms.length || !state.arms[0].lines) return;
    const means = state.arms.map((a) => a.mean);
    const lo = Math.min(...means), hi = Math.max(...means);
    const best = state.job && state.job.best ? state.job.best.index : null;
    const order = [...state.arms].sort((a, b) => (a.active - b.active) || (a.mean - b.mean));
    for (const arm of order) {
      const isBest = arm.index === best;
      const g = GPIS.graspGroup(pic, arm.lines, {
        color: GPIS.viridis(hi > lo ? (arm.mean - lo) / (hi - lo) : 1),
        width: isBest ? 3.5 : 1.6, opacity: 1, label: isBest ? `#${arm.index}` : null,
        index: arm.index, active: arm.active, best: isBest,
      });
      g.removeAttribute("opacity");
      const old = state.groups.get(arm.index);
      // Keep the element so the opacity change is a CSS transition: eliminated arms fade.
      const keep = old || g;
      if (old) old.replaceChildren(...g.childNodes);
      keep.setAttribute("class", g.getAttribute("class"));
      keep.style.opacity = arm.active || isBest ? "1" : "0.18";
      keep.append(el("title", {}, `#${arm.index}: E[Q] ${fmt.q(arm.mean)} ${fmt.ci(arm.ci)}, `
        + `${arm.pulls} pulls${arm.active ? "" : " (eliminated)"}`));
      state.groups.set(arm.index, keep);
      pic.grasps.append(keep);  // moves it: drawn in order, the best last (on top)
    }
    $("#grasp-count").textContent = `${state.arms.length} grasp plans, `
      + `${state.arms.filter((a) => a.active).length} in the active set`;
  }

  function renderArms() {
    const pfc = state.arms.some((a) => pfcOf(a) !== null);
    if (!state.table || pfc !== state.pfc) {
      state.pfc = pfc;
      const cols = [
        { key: "index", label: "#", num: true, value: (a) => a.index, cell: (a) => `#${a.index}` },
        { key: "mean", label: "E[Q]", num: true, value: (a) => a.mean, cell: (a) => fmt.q(a.mean) },
        { key: "interval", label: "interval", num: true, value: (a) => a.ci[0],
          cell: (a) => fmt.ci(a.ci) },
        { key: "width", label: "width", num: true, value: (a) => a.ci[1] - a.ci[0],
          cell: (a) => fmt.q(a.ci[1] - a.ci[0]) },
        { key: "pulls", label: "pulls", num: true, value: (a) => a.pulls,
          cell: (a) => fmt.int(a.pulls) },
      ];
      if (pfc) {
        cols.push({ key: "pfc", label: "P(force closure)", num: true,
          value: (a) => pfcOf(a) ?? -1, cell: (a) => fmt.p(pfcOf(a)) });
      }
      cols.push({ key: "active", label: "active set", num: false, value: (a) => (a.active ? 0 : 1),
        cell: (a) => (a.active ? "active" : "eliminated") });
      state.table = GB.sortableTable($("#arms"), cols, { key: "mean", desc: true });
    }
    state.table.set(state.arms);
    PLOTS.pulls($("#pulls"), state.arms);
  }

  async function refreshArms(force) {
    if (state.armsBusy) {
      if (!force) return;
      await state.armsBusy.catch(() => {});
      return refreshArms(true);
    }
    if (!force && performance.now() - state.armsAt < 1000) return;
    state.armsBusy = (async () => {
      const out = await api(`/v1/jobs/${enc(jobId)}/arms?lines=true`);
      state.arms = out.arms;
      state.armsAt = performance.now();
      drawGrasps();
      renderArms();
    })();
    try {
      await state.armsBusy;
    } finally {
      state.armsBusy = null;
    }
  }

  function onSnapshot(j) {
    const before = state.job && state.job.best ? state.job.best.index : null;
    state.job = j;
    // A new recommendation is highlighted at once, not at the next re-read of the arms.
    if (j.best && j.best.index !== before) drawGrasps();
    if (j.top && j.top.length) {
      const prev = state.history[state.history.length - 1];
      const point = { t: j.elapsed_s, arms: j.top.map((a) => ({ index: a.index, mean: a.mean,
        ci: a.ci, pulls: a.pulls })) };
      if (prev && prev.t === point.t) state.history[state.history.length - 1] = point;
      else state.history.push(point);
      PLOTS.intervals($("#intervals"), state.history);
    }
    renderHeader(j);
    renderBest(j);
    renderFinal(j);
  }

  async function follow() {
    const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
    while (!TERMINAL.includes(state.job.status)) {
      try {
        await stream(`/v1/jobs/${enc(jobId)}/events`, (kind, data) => {
          onSnapshot(JSON.parse(data));
          refreshArms(kind === "end").catch(GB.showError);
        });
      } catch (err) {
        if (err.status === 404) throw err;
        await sleep(1000);  // the stream broke: read the job and try again
      }
      onSnapshot(await api(`/v1/jobs/${enc(jobId)}`));
    }
  }

  async function main() {
    let job;
    try {
      job = await api(`/v1/jobs/${enc(jobId)}`);
    } catch (err) {
      if (err.status === 404 || err.status === 422) { GB.notFound("Job", jobId, err); return; }
      throw err;
    }
    document.title = `Job ${job.id} – graspbandit`;
    onSnapshot(job);
    if (job.shape_id) {
      const field = await api(`/v1/shapes/${enc(job.shape_id)}/field`);
      state.pic = GPIS.draw($("#picture"), field);
    }
    await refreshArms(true);
    await follow();
    await refreshArms(true);
    onSnapshot(state.job);
    document.body.dataset.state = "final";  // the job ended and every view shows its end
  }

  GB.start(main);
})();
