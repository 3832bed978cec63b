// accel-rt dashboard: the page's side. Subscribes to /ws (messages: docs/DASHBOARD.md),
// keeps the points of the last 5 minutes and draws them with the vendored uPlot.
"use strict";

(function () {
  const HISTORY_S = 300;
  const $ = (id) => document.getElementById(id);
  const pts = { t: [], a: [], s: [], amp: [], flag: [], mismatch: [] };
  const SHADE = {
    degraded: "rgba(255,165,0,0.25)",
    fault: "rgba(220,0,0,0.22)",
    mismatch: "rgba(128,48,192,0.14)",
  };
  let spans = [];
  let span = Number($("span").value);
  let ref = null; // the acceleration plotted as its deviation from ref (m/s²)
  let ended = false;
  let dirty = false;

  // -- formatting -------------------------------------------------------------------
  function decimalsFor(sigma) {
    // digits down to a tenth of σ, so the value shows what the estimate resolves
    if (!(sigma > 0)) return 7;
    return Math.min(10, Math.max(4, Math.ceil(-Math.log10(sigma)) + 1));
  }
  function fmtCount(v) { return v === undefined || v === null ? "—" : String(v); }
  function fmtTime(t) {
    const d = new Date(t * 1000);
    return d.toLocaleTimeString([], { hour12: false }) + "." +
      String(d.getMilliseconds()).padStart(3, "0");
  }

  // -- plots --------------------------------------------------------------------------
  function width() { return Math.max(400, document.querySelector(".plots").clientWidth - 12); }

  function shadeSpans(u) {
    const ctx = u.ctx, b = u.bbox;
    const [x0, x1] = [u.scales.x.min, u.scales.x.max];
    ctx.save();
    for (const [t0, t1, kind] of spans) {
      if (t1 < x0 || t0 > x1) continue;
      const p0 = u.valToPos(Math.max(t0, x0), "x", true);
      let p1 = u.valToPos(Math.min(t1, x1), "x", true);
      if (p1 - p0 < 2) p1 = p0 + 2; // a one-estimate span stays visible
      if (kind === "mismatch") {
        // the χ² test's MODEL_MISMATCH windows: a band along the top (they may overlap a
        // degraded or fault span, which keeps its full-height shade)
        ctx.fillStyle = SHADE.mismatch;
        ctx.fillRect(p0, b.top, p1 - p0, b.height);
        ctx.fillStyle = "rgba(128,48,192,0.85)";
        ctx.fillRect(p0, b.top, p1 - p0, Math.max(3, b.height * 0.03));
      } else {
        ctx.fillStyle = SHADE[kind] || SHADE.degraded;
        ctx.fillRect(p0, b.top, p1 - p0, b.height);
      }
    }
    ctx.restore();
  }

  const xRange = (u, lo, hi) => [hi - span, hi];
  const timeAxis = { stroke: "#444", grid: { stroke: "#eee" } };

  const accPlot = new uPlot({
    width: width(), height: 260,
    title: "acceleration",
    scales: { x: { time: true, range: xRange } },
    series: [
      {},
      { label: "acceleration (µm/s²)", stroke: "#1f5fbf", width: 1.5,
        value: (u, v) => (v == null ? "—" : v.toFixed(3)) },
      { label: "−σ", stroke: "rgba(31,95,191,0.35)", width: 1,
        value: (u, v) => (v == null ? "—" : v.toFixed(3)) },
      { label: "+σ", stroke: "rgba(31,95,191,0.35)", width: 1,
        value: (u, v) => (v == null ? "—" : v.toFixed(3)) },
    ],
    bands: [{ series: [3, 2], fill: "rgba(31,95,191,0.15)" }],
    axes: [timeAxis, { label: "deviation (µm/s²)", size: 70, grid: { stroke: "#eee" } }],
    hooks: { drawClear: [shadeSpans] },
  }, [[], [], [], []], $("plot-acceleration"));

  const ampPlot = new uPlot({
    width: width(), height: 180,
    title: "swing amplitude",
    scales: { x: { time: true, range: xRange } },
    series: [{}, { label: "amplitude (°)", stroke: "#2a8a3a", width: 1.5,
      value: (u, v) => (v == null ? "—" : v.toFixed(4)) }],
    axes: [timeAxis, { label: "amplitude (°)", size: 70, grid: { stroke: "#eee" } }],
    hooks: { drawClear: [shadeSpans] },
  }, [[], []], $("plot-amplitude"));

  const allanPlot = new uPlot({
    width: width(), height: 220,
    title: "Allan deviation of the acceleration",
    scales: { x: { time: false, distr: 3 }, y: { distr: 3 } },
    series: [
      { label: "τ (s)", value: (u, v) => (v == null ? "—" : v.toPrecision(3)) },
      { label: "Allan deviation (µm/s²)", stroke: "#8a2a8a", width: 1.5,
        points: { show: true, size: 5 }, value: (u, v) => (v == null ? "—" : v.toPrecision(3)) },
    ],
    axes: [
      { label: "τ (s)", grid: { stroke: "#eee" } },
      { label: "Allan deviation (µm/s²)", size: 70, grid: { stroke: "#eee" } },
    ],
  }, [[], []], $("plot-allan"));

  window.addEventListener("resize", () => {
    for (const u of [accPlot, ampPlot, allanPlot]) u.setSize({ width: width(), height: u.height });
  });
  $("span").addEventListener("change", () => { span = Number($("span").value); dirty = true; });

  function visibleFrom() {
    const n = pts.t.length;
    if (!n) return 0;
    const lo = pts.t[n - 1] - span;
    let i = n - 1;
    while (i > 0 && pts.t[i - 1] >= lo) i--;
    return i;
  }

  function chooseRef(a) {
    let sum = 0, n = 0, lo = Infinity, hi = -Infinity;
    for (const v of a) if (v !== null) { sum += v; n++; lo = Math.min(lo, v); hi = Math.max(hi, v); }
    if (!n) return;
    const mean = sum / n;
    // the reference moves only when the data has left it behind, so the curve does not
    // jump at every update
    if (ref === null || Math.abs(mean - ref) > Math.max(hi - lo, 1e-6)) {
      ref = Math.round(mean * 1e6) / 1e6;
      accPlot.root.querySelector(".u-title").textContent =
        `acceleration − ${ref.toFixed(6)} m/s² (deviation in µm/s², band ±σ)`;
    }
  }

  // At most about two points per pixel column are drawn: a bucket of estimates gives its
  // lowest and highest deviation (in time order, so spikes stay visible), the band its
  // widest extent, the amplitude its last value. At 1 kHz a minute holds 60 000 estimates;
  // drawing them all five times a second costs the browser more CPU than the whole run.
  function decimated(i) {
    const n = pts.t.length - i;
    const buckets = Math.max(1, Math.floor(width() / 2));
    const per = Math.max(1, Math.ceil(n / buckets));
    const t = [], dev = [], lo = [], hi = [], amp = [];
    for (let b = i; b < pts.t.length; b += per) {
      const e = Math.min(b + per, pts.t.length);
      let kmin = -1, kmax = -1, vmin = Infinity, vmax = -Infinity, bl = Infinity, bh = -Infinity;
      for (let k = b; k < e; k++) {
        const v = pts.a[k];
        if (v === null || ref === null) continue;
        const d = (v - ref) * 1e6;
        if (d < vmin) { vmin = d; kmin = k; }
        if (d > vmax) { vmax = d; kmax = k; }
        const sg = pts.s[k];
        if (sg !== null) { bl = Math.min(bl, d - sg * 1e6); bh = Math.max(bh, d + sg * 1e6); }
      }
      const ks = kmin < 0 ? [e - 1] : kmin === kmax ? [kmin] : [Math.min(kmin, kmax), Math.max(kmin, kmax)];
      for (const k of ks) {
        const v = pts.a[k];
        t.push(pts.t[k]);
        dev.push(v === null || ref === null ? null : (v - ref) * 1e6);
        lo.push(bl === Infinity ? null : bl);
        hi.push(bh === -Infinity ? null : bh);
        amp.push(pts.amp[k]);
      }
    }
    return [t, dev, lo, hi, amp];
  }

  function redraw() {
    dirty = false;
    const i = visibleFrom();
    chooseRef(pts.a.slice(i));
    const [t, dev, lo, hi, amp] = decimated(i);
    accPlot.setData([t, dev, lo, hi]);
    ampPlot.setData([t, amp]);
  }

  // -- messages -------------------------------------------------------------------------
  function addPoints(p) {
    for (const k of Object.keys(pts)) pts[k].push(...(p[k] || p.t.map(() => 0)));
    const n = pts.t.length;
    if (n && pts.t[n - 1] - pts.t[0] > HISTORY_S * 1.1) {
      let i = 0;
      while (pts.t[i] < pts.t[n - 1] - HISTORY_S) i++;
      for (const k of Object.keys(pts)) pts[k].splice(0, i);
    }
    if (p.t.length) dirty = true;
  }

  function showLatest(m) {
    const L = m.latest, H = m.health;
    if (L && L.acceleration !== null) {
      const d = decimalsFor(L.sigma);
      const el = $("acceleration");
      el.textContent = `${L.acceleration.toFixed(d)} ± ${L.sigma === null ? "—" : L.sigma.toExponential(1)} m/s²`;
      el.dataset.value = String(L.acceleration);
      $("sigma").textContent = L.sigma === null ? "—" : `${L.sigma.toExponential(2)} m/s²`;
      $("amplitude").textContent = L.amplitude_deg === null ? "—" : `${L.amplitude_deg.toFixed(4)}°`;
    }
    if (H) {
      const st = $("state");
      st.textContent = H.state;
      st.className = "state " + H.state;
      $("rate").textContent = H.rate_hz === null || H.rate_hz === undefined ? "—" : `${H.rate_hz.toFixed(0)} Hz`;
      const c = H.counters || {};
      for (const k of ["gaps", "crc_errors", "resets", "lost", "restarts", "duplicates", "behind"]) {
        $(k).textContent = fmtCount(c[k]);
      }
      const hasMismatch = c.mismatch !== undefined;
      for (const el of document.querySelectorAll(".mismatch")) el.hidden = !hasMismatch;
      if (hasMismatch) $("mismatch").textContent = fmtCount(c.mismatch);
      const alert = H.stall || H.output_error;
      $("alert").hidden = !alert;
      $("alert").textContent = alert || "";
    }
    if (m.spans) {
      spans = m.spans;
      $("spans_total").textContent = String(m.spans_total);
      const ul = $("spans");
      ul.replaceChildren(...spans.slice(-10).reverse().map(([t0, t1, kind]) => {
        const li = document.createElement("li");
        li.textContent = `${fmtTime(t0)}  ${(t1 - t0).toFixed(2).padStart(7)} s  ${kind}`;
        return li;
      }));
    }
    if (m.dashboard) $("dropped").textContent = String(m.dashboard.dropped);
  }

  function showAllan(al) {
    if (!al) return;
    allanPlot.setData([al.tau, al.adev.map((v) => (v === null ? null : v * 1e6))]);
    $("allan-note").textContent = al.independent
      ? `over ${Math.floor(al.count / al.decimation)} independent estimates ` +
        `(1 in ${al.decimation}: disjoint windows of ${al.window} samples); updated every few seconds`
      : `overlapping Allan deviation of all ${al.count} estimates: they share samples, so it ` +
        `rises up to τ ≈ the window (fewer than 16 disjoint windows yet)`;
  }

  function onMessage(ev) {
    const m = JSON.parse(ev.data);
    if (m.type === "snapshot") {
      for (const k of Object.keys(pts)) pts[k] = [];
      addPoints(m.points);
      dirty = true;
      if (m.meta) {
        if (m.meta.title) $("title").textContent = m.meta.title;
        if (m.meta.source) $("source").textContent = m.meta.source;
      }
      showLatest(m);
      showAllan(m.allan);
    } else if (m.type === "update") {
      addPoints(m.points);
      showLatest(m);
    } else if (m.type === "allan") {
      showAllan(m);
    } else if (m.type === "end") {
      ended = true;
      setConn("run ended", "down");
    }
  }

  function setConn(text, cls) {
    const c = $("connection");
    c.textContent = text;
    c.className = "conn " + cls;
  }

  function connect() {
    const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
    ws.onopen = () => setConn("live", "live");
    ws.onmessage = onMessage;
    ws.onclose = () => {
      if (ended) return;
      setConn("disconnected: retrying…", "down");
      setTimeout(connect, 2000);
    };
  }

  // redraw at most every 200 ms, and only after new data: no animation-frame loop (a
  // browser on the instrument's own machine shares its CPU with the run)
  setInterval(() => { if (dirty) redraw(); }, 200);
  connect();
})();
