/* The GPIS picture in SVG (paper Figs. 5 and 7), drawn from GET /v1/shapes/{id}/field:
 * the posterior mean as a diverging colour field, the mean outline (its zero level set,
 * black), sampled outlines (grey), unobserved cells (hatched), the centre of mass (×),
 * and grasp plans as arrows from each line's start a to its end b.
 * Outlines by marching squares on the cell centres, as matplotlib's contour does. */
"use strict";

const GPIS = (() => {
  const { el } = GB;

  /* Zero crossings of f (rows×cols) as segments in grid coordinates [c, r]. */
  function contour(f, level = 0) {
    const rows = f.length, cols = f[0].length;
    const segs = [];
    const t = (a, b) => (a === b ? 0.5 : (level - a) / (b - a));
    for (let r = 0; r < rows - 1; r++) {
      for (let c = 0; c < cols - 1; c++) {
        const v0 = f[r][c], v1 = f[r][c + 1], v2 = f[r + 1][c + 1], v3 = f[r + 1][c];
        const idx = (v0 > level ? 1 : 0) | (v1 > level ? 2 : 0) | (v2 > level ? 4 : 0)
          | (v3 > level ? 8 : 0);
        if (idx === 0 || idx === 15) continue;
        const bottom = [c + t(v0, v1), r], right = [c + 1, r + t(v1, v2)];
        const top = [c + t(v3, v2), r + 1], left = [c, r + t(v0, v3)];
        const centre = (v0 + v1 + v2 + v3) / 4 > level;
        switch (idx) {
          case 1: case 14: segs.push([left, bottom]); break;
          case 2: case 13: segs.push([bottom, right]); break;
          case 3: case 12: segs.push([left, right]); break;
          case 4: case 11: segs.push([right, top]); break;
          case 6: case 9: segs.push([bottom, top]); break;
          case 7: case 8: segs.push([left, top]); break;
          case 5: // saddles: the cell centre decides which corners connect
            if (centre) { segs.push([left, top]); segs.push([bottom, right]); }
            else { segs.push([left, bottom]); segs.push([right, top]); }
            break;
          case 10:
            if (centre) { segs.push([left, bottom]); segs.push([right, top]); }
            else { segs.push([left, top]); segs.push([bottom, right]); }
            break;
        }
      }
    }
    return segs;
  }

  /* Perceptual sequential palette (viridis stops) for t in [0, 1]. */
  const VIRIDIS = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
  function viridis(t) {
    t = Math.min(1, Math.max(0, Number.isFinite(t) ? t : 0));
    const x = t * (VIRIDIS.length - 1), i = Math.min(VIRIDIS.length - 2, Math.floor(x));
    const u = x - i, a = VIRIDIS[i], b = VIRIDIS[i + 1];
    const ch = (k) => Math.round(a[k] + u * (b[k] - a[k]));
    return `rgb(${ch(0)}, ${ch(1)}, ${ch(2)})`;
  }
  /* Diverging blue (inside, < 0) – white – red (outside, > 0) for the mean SDF; each side
   * scaled to its own extreme, so a thin object's inside is as visible as the far outside. */
  function diverging(v, lim) {
    const t = Math.max(-1, Math.min(1, v / (v < 0 ? lim[0] : lim[1])));
    const w = 1 - Math.abs(t);
    const [r, g, b] = t < 0 ? [33, 102, 172] : [178, 24, 43];
    const mix = (x) => Math.round(x + (255 - x) * w);
    return `rgb(${mix(r)}, ${mix(g)}, ${mix(b)})`;
  }

  /* Draw the field into svg (an <svg> element, emptied); returns the picture's mapping. */
  function draw(svg, field, size = 520) {
    const ws = field.workspace;
    const [rows, cols] = ws.size;
    const h = ws.resolution, [x0, y0] = ws.origin;
    const xmin = x0 - h / 2, ymin = y0 - h / 2;
    const xmax = x0 + (cols - 0.5) * h, ymax = y0 + (rows - 0.5) * h;
    const W = size, H = size * (ymax - ymin) / (xmax - xmin);
    const px = (x) => ((x - xmin) / (xmax - xmin)) * W;
    const py = (y) => H - ((y - ymin) / (ymax - ymin)) * H;
    const gx = (c) => px(x0 + c * h), gy = (r) => py(y0 + r * h);
    const cw = W / cols, chh = H / rows;
    svg.replaceChildren();
    svg.setAttribute("viewBox", `0 0 ${W} ${H}`);
    svg.setAttribute("width", W);
    svg.setAttribute("height", H);
    svg.setAttribute("role", "img");
    svg.append(el("title", {}, "GPIS: posterior mean (blue inside, red outside), mean outline "
      + "(black), sampled outlines (grey), unobserved cells (hatched), centre of mass (×)"));
    const defs = el("defs", {},
      el("pattern", { id: "hatch", width: 6, height: 6, patternUnits: "userSpaceOnUse",
        patternTransform: "rotate(45)" },
      el("line", { x1: 0, y1: 0, x2: 0, y2: 6, stroke: "#666", "stroke-width": 1.2 })));
    svg.append(defs);

    const lim = [0, 0];
    for (const row of field.mean) {
      for (const v of row) {
        if (v < 0) lim[0] = Math.max(lim[0], -v);
        else lim[1] = Math.max(lim[1], v);
      }
    }
    lim[0] = lim[0] || 1;
    lim[1] = lim[1] || 1;
    const cells = el("g", { id: "mean-field", opacity: 0.6 });
    for (let r = 0; r < rows; r++) {
      for (let c = 0; c < cols; c++) {
        cells.append(el("rect", { x: (gx(c) - cw / 2).toFixed(2), y: (gy(r) - chh / 2).toFixed(2),
          width: (cw + 0.3).toFixed(2), height: (chh + 0.3).toFixed(2),
          fill: diverging(field.mean[r][c], lim) }));
      }
    }
    svg.append(cells);

    if (field.observed) {
      const hidden = el("g", { id: "unobserved" });
      let n = 0;
      for (let r = 0; r < rows; r++) {
        for (let c = 0; c < cols; c++) {
          if (field.observed[r][c]) continue;
          n++;
          hidden.append(el("rect", { x: (gx(c) - cw / 2).toFixed(2), y: (gy(r) - chh / 2).toFixed(2),
            width: cw.toFixed(2), height: chh.toFixed(2), fill: "url(#hatch)" }));
        }
      }
      hidden.setAttribute("data-cells", n);
      svg.append(hidden);
    }

    const pathOf = (f) => contour(f).map(([a, b]) =>
      `M${gx(a[0]).toFixed(1)} ${gy(a[1]).toFixed(1)}L${gx(b[0]).toFixed(1)} ${gy(b[1]).toFixed(1)}`,
    ).join("");
    const sampled = el("g", { id: "sampled-outlines", "data-count": field.samples.length });
    for (const f of field.samples) {
      sampled.append(el("path", { d: pathOf(f), fill: "none", stroke: "#555",
        "stroke-width": 0.8, opacity: 0.55 }));
    }
    svg.append(sampled);
    svg.append(el("path", { id: "mean-outline", d: pathOf(field.mean), fill: "none",
      stroke: "#000", "stroke-width": 2.2 }));

    const [cx, cy] = field.center_of_mass;
    const X = px(cx), Y = py(cy), s = 7;
    svg.append(el("g", { id: "center-of-mass", stroke: "#000", "stroke-width": 2.5 },
      el("title", {}, `centre of mass (${cx.toFixed(4)}, ${cy.toFixed(4)}) m`),
      el("line", { x1: X - s, y1: Y - s, x2: X + s, y2: Y + s }),
      el("line", { x1: X - s, y1: Y + s, x2: X + s, y2: Y - s })));
    const grasps = el("g", { id: "grasps" });
    svg.append(grasps);
    return { px, py, grasps, W, H };
  }

  /* One grasp plan as arrows a → b; returns its <g>. */
  function graspGroup(pic, lines, { color, width, opacity, label, index, active, best }) {
    const g = el("g", { class: "grasp" + (best ? " best" : "") + (active ? "" : " inactive"),
      "data-index": index, opacity });
    for (const [a, b] of lines) {
      const ax = pic.px(a[0]), ay = pic.py(a[1]), bx = pic.px(b[0]), by = pic.py(b[1]);
      const dx = bx - ax, dy = by - ay, len = Math.hypot(dx, dy) || 1;
      const ux = dx / len, uy = dy / len, head = 5 + 2 * width;
      if (best) {
        g.append(el("line", { x1: ax, y1: ay, x2: bx, y2: by, stroke: "#000",
          "stroke-width": width + 3, "stroke-linecap": "round" }));
      }
      g.append(el("line", { x1: ax, y1: ay, x2: bx - ux * head * 0.8, y2: by - uy * head * 0.8,
        stroke: color, "stroke-width": width, "stroke-dasharray": active ? null : "4 3" }));
      const p = [[bx, by], [bx - ux * head - uy * head * 0.5, by - uy * head + ux * head * 0.5],
        [bx - ux * head + uy * head * 0.5, by - uy * head - ux * head * 0.5]];
      g.append(el("polygon", { points: p.map((q) => q.map((v) => v.toFixed(1)).join(",")).join(" "),
        fill: color, stroke: best ? "#000" : "none" }));
    }
    if (label) {
      const [a] = lines[0];
      g.append(el("text", { x: pic.px(a[0]) + 4, y: pic.py(a[1]) - 6, class: "grasp-label",
        "font-size": 15, "font-weight": 700, fill: "#000", stroke: "#fff", "stroke-width": 3,
        "paint-order": "stroke" }, label));
    }
    return g;
  }

  return { contour, draw, graspGroup, viridis, diverging };
})();
