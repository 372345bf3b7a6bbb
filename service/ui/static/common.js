/* graspbandit operator pages: the API key, JSON and event-stream reads, small helpers.
 * Written for this project (Apache-2.0, like the rest of it); no library, no build step.
 * The key lives in sessionStorage only and travels as an Authorization header, never
 * in a URL, a cookie or the page. */
"use strict";

const GB = (() => {
  const KEY = "graspbandit.apiKey";

  class HttpError extends Error {
    constructor(status, body) {
      super((body && body.message) || `HTTP ${status}`);
      this.status = status;
      this.body = body;
    }
  }

  const key = () => sessionStorage.getItem(KEY);

  function headers(accept) {
    const h = new Headers({ Accept: accept || "application/json" });
    const k = key();
    if (k) h.set("Authorization", "Bearer " + k);
    return h;
  }

  async function api(path, opts = {}) {
    const r = await fetch(path, {
      method: opts.method || "GET",
      headers: headers(opts.accept),
      cache: "no-store",
      credentials: "omit",
      signal: opts.signal,
    });
    if (!r.ok) {
      let body = null;
      try { body = await r.json(); } catch (_) { /* not JSON */ }
      throw new HttpError(r.status, body);
    }
    return opts.text ? r.text() : r.json();
  }

  /* Server-sent events over fetch: EventSource cannot send an Authorization header.
   * Calls onEvent(kind, data) per event; resolves when the server closes the stream. */
  async function stream(path, onEvent, signal) {
    const r = await fetch(path, {
      headers: headers("text/event-stream"), cache: "no-store", credentials: "omit", signal,
    });
    if (!r.ok) {
      let body = null;
      try { body = await r.json(); } catch (_) { /* not JSON */ }
      throw new HttpError(r.status, body);
    }
    const reader = r.body.pipeThrough(new TextDecoderStream()).getReader();
    let buf = "";
    const sep = /\r?\n\r?\n/;
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buf += value;
      let m;
      while ((m = sep.exec(buf)) !== null) {
        const block = buf.slice(0, m.index);
        buf = buf.slice(m.index + m[0].length);
        let kind = "message";
        const data = [];
        for (const line of block.split(/\r?\n/)) {
          if (line.startsWith(":")) continue;
          const i = line.indexOf(":");
          const field = i < 0 ? line : line.slice(0, i);
          const val = i < 0 ? "" : line.slice(i + 1).replace(/^ /, "");
          if (field === "event") kind = val;
          else if (field === "data") data.push(val);
        }
        if (data.length) onEvent(kind, data.join("\n"));
      }
    }
  }

  /* Prometheus text exposition → [{name, labels, value}]. */
  function parseMetrics(text) {
    const out = [];
    const line = /^([a-zA-Z_:][\w:]*)(\{([^}]*)\})?\s+(\S+)/;
    const label = /(\w+)="((?:[^"\\]|\\.)*)"/g;
    for (const l of text.split("\n")) {
      if (!l || l.startsWith("#")) continue;
      const m = line.exec(l);
      if (!m) continue;
      const labels = {};
      if (m[3]) for (const lm of m[3].matchAll(label)) labels[lm[1]] = lm[2];
      out.push({ name: m[1], labels, value: Number(m[4]) });
    }
    return out;
  }

  /* Element builder: el("td", {class: "num"}, "text", child...). Text is always text. */
  function el(tag, attrs, ...children) {
    const svg = ["svg", "g", "path", "line", "rect", "circle", "text", "polygon", "polyline",
      "title", "defs", "pattern", "clipPath"].includes(tag);
    const e = svg ? document.createElementNS("http://www.w3.org/2000/svg", tag)
      : document.createElement(tag);
    for (const [k, v] of Object.entries(attrs || {})) {
      if (v === undefined || v === null || v === false) continue;
      e.setAttribute(k, v === true ? "" : String(v));
    }
    for (const c of children) {
      if (c === null || c === undefined) continue;
      e.append(c instanceof Node ? c : document.createTextNode(String(c)));
    }
    return e;
  }

  const $ = (sel) => document.querySelector(sel);

  const fmt = {
    q: (x) => (x === null || x === undefined || Number.isNaN(x) ? "–" : Number(x).toFixed(4)),
    ci: (ci) => (ci ? `[${fmt.q(ci[0])}, ${fmt.q(ci[1])}]` : "–"),
    int: (n) => (n === null || n === undefined ? "–" : Number(n).toLocaleString("en")),
    s: (x) => (x === null || x === undefined ? "–" : `${Number(x).toFixed(1)} s`),
    p: (x) => (x === null || x === undefined ? "–" : `${(100 * x).toFixed(1)} %`),
    time: (t) => (t ? new Date(t * 1000).toLocaleTimeString("en-GB") : "–"),
    id: (s) => (s && s.length > 16 ? s.slice(0, 16) + "…" : s || "–"),
  };

  function jobLink(id) { return el("a", { href: "/ui/jobs/" + encodeURIComponent(id) }, id); }
  function shapeLink(id) {
    return id ? el("a", { href: "/ui/shapes/" + encodeURIComponent(id) }, fmt.id(id)) : "–";
  }
  function statusBadge(status) {
    return el("span", { class: "status status-" + status }, status);
  }

  function showError(err) {
    const box = $("#error");
    box.replaceChildren(el("h1", {}, "Something went wrong"),
      el("p", {}, err && err.message ? err.message : String(err)));
    box.hidden = false;
  }

  function notFound(kind, id, err) {
    document.title = `Not found – graspbandit`;
    $("#content").hidden = true;
    const box = $("#error");
    box.replaceChildren(
      el("h1", { id: "not-found" }, `${kind} not found`),
      el("p", {}, `There is no ${kind.toLowerCase()} `, el("code", {}, id),
        key() ? " that this API key may see." : " on this server."),
      el("p", { class: "detail" }, err && err.message ? `The API said: ${err.message}` : ""),
      el("p", {}, el("a", { href: "/ui/" }, "Back to the jobs")));
    box.hidden = false;
  }

  function askKey(message, retry) {
    $("#content").hidden = true;
    const section = $("#auth");
    section.hidden = false;
    $("#key-error").textContent = message || "";
    const form = $("#key-form");
    const input = $("#key-input");
    input.focus();
    form.onsubmit = (ev) => {
      ev.preventDefault();
      const value = input.value.trim();
      input.value = "";
      if (!value) return;
      sessionStorage.setItem(KEY, value);
      section.hidden = true;
      retry();
    };
  }

  /* Check access with /v1/info (asks for a key on 401), then run the page's main(info). */
  async function start(main) {
    const forget = $("#forget-key");
    forget.onclick = () => { sessionStorage.removeItem(KEY); location.reload(); };
    let info;
    try {
      info = await api("/v1/info");
    } catch (err) {
      if (err.status === 401) {
        const had = key() !== null;
        sessionStorage.removeItem(KEY);
        askKey(had ? "That key was not accepted: " + err.message : "", () => start(main));
        return;
      }
      showError(err);
      return;
    }
    forget.hidden = !info.auth;
    $("#who").textContent = info.auth ? "signed in with an API key" : "open server (no keys)";
    $("#content").hidden = false;
    try {
      await main(info);
    } catch (err) {
      if (err.status === 401) { sessionStorage.removeItem(KEY); location.reload(); return; }
      showError(err);
    }
  }

  /* Run fn now and every ms while the page is open; errors are shown, not thrown. */
  function every(ms, fn) {
    let stopped = false;
    const tick = async () => {
      if (stopped) return;
      try { await fn(); } catch (err) { showError(err); }
      if (!stopped) setTimeout(tick, ms);
    };
    tick();
    return () => { stopped = true; };
  }

  /* A sortable table: columns [{key, label, num, value(row), cell(row)}]; at most maxRows
   * rows are shown (the first ones in the chosen order), with a caption saying so. */
  function sortableTable(table, columns, initial, maxRows = 500) {
    let state = { ...initial };
    let rows = [];
    const head = el("tr");
    for (const col of columns) {
      const th = el("th", { scope: "col", class: col.num ? "num" : "" });
      if (col.sortable === false) th.append(col.label);
      else {
        const b = el("button", { type: "button", "data-sort": col.key }, col.label);
        b.onclick = () => {
          state = { key: col.key, desc: state.key === col.key ? !state.desc : col.num !== false };
          render();
        };
        th.append(b);
      }
      head.append(th);
    }
    const thead = el("thead", {}, head);
    const tbody = el("tbody");
    table.replaceChildren(thead, tbody);
    function render() {
      const col = columns.find((c) => c.key === state.key);
      const sorted = [...rows].sort((a, b) => {
        const va = col.value(a), vb = col.value(b);
        return (va < vb ? -1 : va > vb ? 1 : 0) * (state.desc ? -1 : 1);
      });
      for (const th of head.children) {
        const b = th.querySelector("button");
        th.removeAttribute("aria-sort");
        if (b && b.dataset.sort === state.key) {
          th.setAttribute("aria-sort", state.desc ? "descending" : "ascending");
        }
      }
      tbody.replaceChildren(...sorted.slice(0, maxRows).map((r) => el("tr",
        { "data-index": r.index },
        ...columns.map((c) => el("td", { class: c.num ? "num" : "" }, c.cell(r))))));
      const note = sorted.length > maxRows
        ? `the first ${maxRows} of ${sorted.length} rows in this order` : null;
      table.querySelector("caption")?.remove();
      if (note) table.prepend(el("caption", { class: "note" }, note));
    }
    return { set(r) { rows = r; render(); } };
  }

  return {
    HttpError, api, stream, parseMetrics, el, $, fmt, jobLink, shapeLink, statusBadge,
    showError, notFound, start, every, sortableTable, key,
  };
})();
