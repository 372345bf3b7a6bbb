/* Two small SVG plots of a job: the top arms' intervals over time, and how pulls are
 * spread over the arms. Series differ by dash pattern and label as well as colour. */
"use strict";

const PLOTS = (() => {
  const { el } = GB;
  const DASHES = [null, "6 3", "2 3", "8 3 2 3", "1 2"];
  const COLOURS = ["#1b6ca8", "#d95f02", "#1a9850", "#7b3294", "#555555"];

  function ticks(lo, hi, n = 5) {
    if (!(hi > lo)) return [lo];
    const step = Math.pow(10, Math.floor(Math.log10((hi - lo) / n)));
    const m = [1, 2, 5, 10].find((k) => (hi - lo) / (k * step) <= n) * step;
    const out = [];
    for (let v = Math.ceil(lo / m) * m; v <= hi + 1e-12; v += m) out.push(+v.toPrecision(10));
    return out;
  }

  function frame(svg, W, H, m, xr, yr, xlabel, ylabel) {
    svg.replaceChildren();
    svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
    svg.setAttribute("width", W);
    svg.setAttribute("height", H);
    svg.setAttribute("role", "img");
    const X = (x) => m.l + ((x - xr[0]) / (xr[1] - xr[0] || 1)) * (W - m.l - m.r);
    const Y = (y) => H - m.b - ((y - yr[0]) / (yr[1] - yr[0] || 1)) * (H - m.t - m.b);
    const axes = el("g", { class: "axes", "font-size": 11, fill: "#222" });
    axes.append(el("line", { x1: m.l, y1: H - m.b, x2: W - m.r, y2: H - m.b, stroke: "#222" }));
    axes.append(el("line", { x1: m.l, y1: m.t, x2: m.l, y2: H - m.b, stroke: "#222" }));
    for (const v of ticks(xr[0], xr[1])) {
      axes.append(el("line", { x1: X(v), x2: X(v), y1: H - m.b, y2: H - m.b + 4, stroke: "#222" }));
      axes.append(el("text", { x: X(v), y: H - m.b + 16, "text-anchor": "middle" }, String(v)));
    }
    for (const v of ticks(yr[0], yr[1])) {
      axes.append(el("line", { x1: m.l - 4, x2: W - m.r, y1: Y(v), y2: Y(v), stroke: "#ddd" }));
      axes.append(el("text", { x: m.l - 6, y: Y(v) + 4, "text-anchor": "end" }, String(v)));
    }
    axes.append(el("text", { x: (m.l + W - m.r) / 2, y: H - 4, "text-anchor": "middle" }, xlabel));
    axes.append(el("text", { x: 12, y: (m.t + H - m.b) / 2, "text-anchor": "middle",
      transform: `rotate(-90 12 ${(m.t + H - m.b) / 2})` }, ylabel));
    svg.append(axes);
    return { X, Y };
  }

  /* history: [{t, arms: [{index, mean, ci, pulls}]}]; shows the arms in the latest top (≤ 5),
   * from their second pull on (before it an interval is the a-priori [0, bound]). The y range
   * fits the latest intervals; earlier, wider ones are clipped at the frame. */
  function intervals(svg, history, W = 620, H = 250) {
    const last = history[history.length - 1];
    const shown = last ? last.arms.slice(0, 5).map((a) => a.index) : [];
    const seen = (a) => a && a.pulls >= 2;
    let lo = Infinity, hi = -Infinity, t0 = Infinity, t1 = 0;
    for (const h of history) {
      for (const a of h.arms) {
        if (!shown.includes(a.index) || !seen(a)) continue;
        t0 = Math.min(t0, h.t);
        t1 = Math.max(t1, h.t);
      }
    }
    for (const a of last ? last.arms : []) {
      if (!shown.includes(a.index)) continue;
      lo = Math.min(lo, a.ci[0]);
      hi = Math.max(hi, a.ci[1]);
    }
    if (!Number.isFinite(lo)) { lo = 0; hi = 1; }
    if (!Number.isFinite(t0)) t0 = 0;
    const pad = (hi - lo) * 0.15 || 0.01;
    const m = { l: 52, r: 56, t: 10, b: 34 };
    const { X, Y } = frame(svg, W, H, m, [Math.floor(t0), Math.max(t1, Math.floor(t0) + 0.1)],
      [Math.max(0, lo - pad), hi + pad], "elapsed (s)", "E[Q] and interval");
    svg.append(el("title", {}, "The top arms' posterior mean and interval over time"));
    svg.append(el("defs", {}, el("clipPath", { id: "plot-area" },
      el("rect", { x: m.l, y: m.t, width: W - m.l - m.r, height: H - m.t - m.b }))));
    const labels = [];
    shown.forEach((index, k) => {
      const pts = history.map((h) => [h.t, h.arms.find((a) => a.index === index)])
        .filter(([, a]) => seen(a));
      if (!pts.length) return;
      const colour = COLOURS[k % COLOURS.length];
      const band = [...pts.map(([t, a]) => `${X(t).toFixed(1)},${Y(a.ci[1]).toFixed(1)}`),
        ...[...pts].reverse().map(([t, a]) => `${X(t).toFixed(1)},${Y(a.ci[0]).toFixed(1)}`)];
      const g = el("g", { class: "series", "data-index": index, "clip-path": "url(#plot-area)" });
      if (pts.length > 1) {
        g.append(el("polygon", { points: band.join(" "), fill: colour, opacity: 0.13 }));
      } else {
        const [t, a] = pts[0];
        g.append(el("line", { x1: X(t), x2: X(t), y1: Y(a.ci[0]), y2: Y(a.ci[1]), stroke: colour,
          "stroke-width": 6, opacity: 0.35 }));
      }
      g.append(el("polyline", { points: pts.map(([t, a]) => `${X(t).toFixed(1)},${Y(a.mean).toFixed(1)}`)
        .join(" "), fill: "none", stroke: colour, "stroke-width": 2,
        "stroke-dasharray": DASHES[k % DASHES.length] }));
      const [tl, al] = pts[pts.length - 1];
      g.append(el("circle", { cx: X(tl), cy: Y(al.mean), r: 3, fill: colour }));
      labels.push({ x: X(tl) + 6, y: Y(al.mean) + 4, colour, index });
      svg.append(g);
    });
    labels.sort((a, b) => a.y - b.y);
    for (let i = 1; i < labels.length; i++) {
      labels[i].y = Math.max(labels[i].y, labels[i - 1].y + 13);  // no overlapping labels
    }
    for (const l of labels) {
      svg.append(el("text", { x: l.x, y: l.y, "font-size": 12, fill: l.colour,
        "font-weight": 700, class: "series-label" }, `#${l.index}`));
    }
  }

  /* Pulls per arm, arms ranked by posterior mean (best left); eliminated arms pale. */
  function pulls(svg, arms, W = 620, H = 200) {
    const ranked = [...arms].sort((a, b) => b.mean - a.mean);
    const max = Math.max(1, ...ranked.map((a) => a.pulls));
    const m = { l: 52, r: 10, t: 10, b: 34 };
    const { X, Y } = frame(svg, W, H, m, [0, ranked.length], [0, max],
      "arms ranked by posterior mean (best left)", "pulls");
    svg.append(el("title", {}, "Pulls per arm; eliminated arms pale and hatched"));
    const g = el("g", { id: "pull-bars" });
    const bw = Math.max(1, X(1) - X(0) - (ranked.length > 60 ? 0 : 1));
    ranked.forEach((a, i) => {
      g.append(el("rect", { x: X(i).toFixed(1), y: Y(a.pulls).toFixed(1), width: bw.toFixed(1),
        height: (Y(0) - Y(a.pulls)).toFixed(1), fill: a.active ? "#1b6ca8" : "#b8c7d6",
        "data-index": a.index },
      el("title", {}, `#${a.index}: ${a.pulls} pulls, E[Q] ${a.mean.toFixed(4)}`
        + (a.active ? "" : " (eliminated)"))));
    });
    svg.append(g);
  }

  return { intervals, pulls, COLOURS };
})();
