// encircle station page: live map, fleet panel and commands (no external resources).
"use strict";
(function () {
  const params = new URLSearchParams(window.location.search);
  if (params.has("token")) {
    sessionStorage.setItem("encircle-token", params.get("token"));
    history.replaceState(null, "", window.location.pathname); // the token leaves the address bar
  }
  const TOKEN = sessionStorage.getItem("encircle-token") || "";
  const $ = (id) => document.getElementById(id);
  const fmt = (v, d = 2) => (v === null || v === undefined ? "–" : Number(v).toFixed(d));

  async function api(path, options = {}) {
    const headers = Object.assign({ Authorization: "Bearer " + TOKEN }, options.headers || {});
    const resp = await fetch(path, Object.assign({}, options, { headers, cache: "no-store" }));
    const text = await resp.text();
    let doc = null;
    try { doc = JSON.parse(text); } catch (e) { doc = { error: text }; }
    if (!resp.ok) throw new Error((doc && doc.error) || resp.statusText);
    return doc;
  }

  // ------------------------------------------------------------------ map
  const map = L.map("map", { zoomSnap: 0.25, attributionControl: false });
  L.control.scale({ imperial: false, maxWidth: 160 }).addTo(map);
  map.setView([0, 0], 3);
  const gridLayer = L.layerGroup().addTo(map);
  const shapeLayer = L.layerGroup().addTo(map);
  const trailLayer = L.layerGroup().addTo(map);
  const droneLayer = L.layerGroup().addTo(map);
  let fitted = false;
  let reference = null;
  const markers = new Map();
  const trails = new Map();
  let curve = null;
  let targetMarkers = [];
  let cMarker = null;
  let dragging = false;

  function metresPerDegree(lat) {
    return [111320.0, 111320.0 * Math.cos((lat * Math.PI) / 180)];
  }

  function drawGrid() {
    gridLayer.clearLayers();
    if (!reference) return;
    const b = map.getBounds();
    const size = map.getSize();
    const [mLat, mLon] = metresPerDegree(reference.lat);
    const widthM = (b.getEast() - b.getWest()) * mLon;
    const target = (widthM / size.x) * 100; // about 100 px between lines
    const steps = [1, 2, 5, 10, 20, 50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000];
    const step = steps.find((s) => s >= target) || steps[steps.length - 1];
    const style = { color: "#b0b7ae", weight: 1, opacity: 0.7, interactive: false };
    const n0 = Math.floor(((b.getSouth() - reference.lat) * mLat) / step);
    const n1 = Math.ceil(((b.getNorth() - reference.lat) * mLat) / step);
    const e0 = Math.floor(((b.getWest() - reference.lon) * mLon) / step);
    const e1 = Math.ceil(((b.getEast() - reference.lon) * mLon) / step);
    if (n1 - n0 > 400 || e1 - e0 > 400) return;
    for (let n = n0; n <= n1; n++) {
      const lat = reference.lat + (n * step) / mLat;
      L.polyline([[lat, b.getWest()], [lat, b.getEast()]], Object.assign({}, style, n === 0 ? { color: "#7a8577" } : {})).addTo(gridLayer);
    }
    for (let e = e0; e <= e1; e++) {
      const lon = reference.lon + (e * step) / mLon;
      L.polyline([[b.getSouth(), lon], [b.getNorth(), lon]], Object.assign({}, style, e === 0 ? { color: "#7a8577" } : {})).addTo(gridLayer);
    }
  }
  map.on("moveend zoomend resize", drawGrid);

  function heading(d) {
    // the vehicle's own heading when it reports one, else its course over ground
    return d.yaw_deg !== null && d.yaw_deg !== undefined ? d.yaw_deg : d.course_deg;
  }

  function droneIcon(d) {
    const h = heading(d);
    const yaw = h === null ? 0 : h;
    const arrow = h === null
      ? '<circle cx="11" cy="11" r="6" />'
      : '<path d="M11 1 L18 19 L11 15 L4 19 Z" transform="rotate(' + yaw.toFixed(0) + ' 11 11)" />';
    const body = arrow;
    const label = d.slot === null ? "?" : String(d.slot);
    return L.divIcon({
      className: "drone-icon drone-marker " + d.health,
      iconSize: [22, 22],
      iconAnchor: [11, 11],
      html: '<svg viewBox="0 0 22 22">' + body + '<text class="lbl" x="20" y="6">' + label + "</text></svg>",
    });
  }

  function render(state) {
    reference = state.reference;
    const ref = [reference.lat, reference.lon];
    const pts = state.shape.curve.map((p) => [p[0], p[1]]);
    if (!curve) curve = L.polygon(pts, { color: "#1565c0", weight: 2, fill: false, interactive: false }).addTo(shapeLayer);
    else curve.setLatLngs(pts);
    targetMarkers.forEach((m) => shapeLayer.removeLayer(m));
    targetMarkers = state.shape.targets.map((t) =>
      L.circleMarker([t.lat, t.lon], { radius: 4, color: "#1565c0", weight: 1, fillOpacity: 0.2, interactive: false }).addTo(shapeLayer));
    if (!cMarker) {
      cMarker = L.marker(ref, {
        draggable: state.mode === "live",
        icon: L.divIcon({ className: "c-icon", iconSize: [20, 20], iconAnchor: [10, 10] }),
        title: "reference point C (drag to move)",
      }).addTo(shapeLayer);
      cMarker.on("dragstart", () => { dragging = true; });
      cMarker.on("dragend", () => {
        dragging = false;
        const p = cMarker.getLatLng();
        command({ kind: "pose", reference: { lat: p.lat, lon: p.lng } });
      });
    } else if (!dragging) cMarker.setLatLng(ref);
    if (!fitted && pts.length) { map.fitBounds(L.latLngBounds(pts).pad(0.6)); fitted = true; drawGrid(); }

    const seen = new Set();
    for (const d of state.drones) {
      seen.add(d.id);
      const h = heading(d);
      const key = d.health + "|" + (h === null ? "x" : Math.round(h / 5)) + "|" + d.slot;
      let m = markers.get(d.id);
      if (!m) {
        m = L.marker([d.lat, d.lon], { icon: droneIcon(d), keyboard: false }).addTo(droneLayer);
        m.iconKey = key;
        markers.set(d.id, m);
      } else {
        m.setLatLng([d.lat, d.lon]);
        if (m.iconKey !== key) { m.setIcon(droneIcon(d)); m.iconKey = key; }
      }
      m.getElement() && m.getElement().setAttribute("data-drone", d.id);
      const tr = d.trail.concat([[d.lat, d.lon]]);
      let t = trails.get(d.id);
      if (!t) { t = L.polyline(tr, { color: "#555", weight: 1.5, opacity: 0.6, interactive: false }).addTo(trailLayer); trails.set(d.id, t); }
      else t.setLatLngs(tr);
    }
    for (const [id, m] of markers) if (!seen.has(id)) { droneLayer.removeLayer(m); markers.delete(id); }
    for (const [id, t] of trails) if (!seen.has(id)) { trailLayer.removeLayer(t); trails.delete(id); }

    const f = state.fleet;
    $("f-size").textContent = f.size;
    $("f-epoch").textContent = state.epoch + (state.command_epoch ? " / cmd " + state.command_epoch : "");
    $("f-rms").textContent = fmt(f.formation_rms_m) + " m";
    $("f-max").textContent = fmt(f.formation_max_m) + " m";
    $("f-spacing").textContent = fmt(f.spacing_error_deg, 1) + "°";
    $("f-sep").textContent = fmt(f.min_separation_m) + " m";
    $("f-rate").textContent = fmt(f.messages_per_s, 1);
    $("f-rejected").textContent = f.rejected;
    $("f-adopted").textContent = f.adopted + " of " + f.size + " fly epoch " + state.epoch;
    const alarms = $("alarms");
    alarms.replaceChildren(...state.alarms.map((a) => { const li = document.createElement("li"); li.textContent = a.message; return li; }));
    const body = $("drones").querySelector("tbody");
    body.replaceChildren(...state.drones.map((d) => {
      const tr = document.createElement("tr");
      for (const v of [d.slot === null ? "?" : d.slot, d.epoch, d.phase + (d.failsafe ? " / " + d.failsafe : ""), fmt(d.error_m), fmt(d.age_s, 1), d.battery_pct === null ? "–" : d.battery_pct + "%"]) {
        const td = document.createElement("td"); td.textContent = v; tr.appendChild(td);
      }
      tr.className = d.health;
      return tr;
    }));
    const focused = document.activeElement;
    const editing = focused && /^(INPUT|SELECT|TEXTAREA)$/.test(focused.tagName) && $("controls").contains(focused);
    if (!editing) {
      $("c-lat").value = reference.lat.toFixed(7);
      $("c-lon").value = reference.lon.toFixed(7);
      $("c-alt").value = reference.alt_m.toFixed(1);
      $("p-scale").value = state.pose.scale_m.toFixed(2);
      $("p-rot").value = state.pose.rotation_deg.toFixed(1);
      $("p-axis").value = state.pose.tilt.axis.map((v) => Number(v.toFixed(3))).join(",");
      $("p-tilt").value = state.pose.tilt.angle_deg.toFixed(1);
    }
    window.encircleState = state; // for scripts and tests
  }

  // ------------------------------------------------------------------ commands
  let lastState = null;
  async function command(doc) {
    const out = $("result");
    try {
      const r = await api("/api/command", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(doc) });
      out.className = ""; out.textContent = doc.kind + " sent as epoch " + r.epoch;
    } catch (e) {
      out.className = "error"; out.textContent = doc.kind + " refused: " + e.message;
    }
  }
  const num = (id) => Number($(id).value);
  $("cmd-hold").onclick = () => command({ kind: "hold" });
  $("cmd-land").onclick = () => { if (confirm("Land every drone?")) command({ kind: "land" }); };
  $("cmd-return").onclick = () => { if (confirm("Return every drone to launch?")) command({ kind: "return" }); };
  $("cmd-resume").onclick = () => command({ kind: "resume" });
  $("c-move").onclick = () => command({ kind: "pose", reference: { lat: num("c-lat"), lon: num("c-lon"), alt_m: num("c-alt") } });
  $("p-apply").onclick = () => command({
    kind: "pose", scale_m: num("p-scale"), rotation_deg: num("p-rot"),
    tilt: { axis: $("p-axis").value.split(",").map(Number), angle_deg: num("p-tilt") },
  });
  $("rotate90").onclick = () => {
    const rot = lastState ? lastState.pose.rotation_deg : num("p-rot");
    command({ kind: "pose", rotation_deg: rot + 90 });
  };
  $("f-apply").onclick = () => command({ kind: "follow", rate_deg_s: num("f-speed") });
  $("s-send").onclick = () => command({ kind: "mission", builtin: $("s-builtin").value, harmonics: num("s-harm") });
  $("s-upload").onclick = () => {
    const file = $("s-file").files[0];
    if (!file) { $("result").className = "error"; $("result").textContent = "choose a CSV or GeoJSON file first"; return; }
    const reader = new FileReader();
    reader.onload = () => {
      const kind = /\.csv$/i.test(file.name) ? "csv" : "geojson";
      const doc = { kind: "mission", harmonics: num("s-harm") };
      doc[kind] = String(reader.result);
      command(doc);
    };
    reader.readAsText(file);
  };

  // ------------------------------------------------------------------ data
  function show(state) { lastState = state; render(state); }

  async function streamLoop() {
    for (;;) {
      try {
        const resp = await fetch("/api/stream", { headers: { Authorization: "Bearer " + TOKEN }, cache: "no-store" });
        if (!resp.ok) throw new Error("stream: HTTP " + resp.status);
        $("mode").textContent = "live"; $("mode").className = "badge live";
        const reader = resp.body.getReader();
        const decoder = new TextDecoder();
        let buf = "";
        for (;;) {
          const { value, done } = await reader.read();
          if (done) break;
          buf += decoder.decode(value, { stream: true });
          let i;
          while ((i = buf.indexOf("\n\n")) >= 0) {
            const block = buf.slice(0, i); buf = buf.slice(i + 2);
            const data = block.split("\n").filter((l) => l.startsWith("data: ")).map((l) => l.slice(6)).join("\n");
            if (data) show(JSON.parse(data));
          }
        }
      } catch (e) {
        $("mode").textContent = "no link"; $("mode").className = "badge lost";
        $("result").className = "error"; $("result").textContent = e.message;
      }
      await new Promise((r) => setTimeout(r, 2000));
    }
  }

  async function replayMode(cfg) {
    $("replay").hidden = false;
    $("controls").hidden = true;
    $("mode").textContent = "replay"; $("mode").className = "badge replay";
    const slider = $("replay-t");
    slider.max = String(cfg.duration_s);
    let timer = null;
    let pending = false;
    async function load() {
      if (pending) return;
      pending = true;
      try { show(await api("/api/state?t=" + slider.value)); $("replay-label").textContent = Number(slider.value).toFixed(1) + " s of " + cfg.duration_s.toFixed(1) + " s"; }
      finally { pending = false; }
    }
    slider.oninput = load;
    $("replay-play").onclick = () => {
      if (timer) { clearInterval(timer); timer = null; $("replay-play").textContent = "play"; return; }
      $("replay-play").textContent = "pause";
      timer = setInterval(() => {
        const t = Math.min(Number(slider.value) + 0.5, cfg.duration_s);
        slider.value = String(t); load();
        if (t >= cfg.duration_s) { clearInterval(timer); timer = null; $("replay-play").textContent = "play"; }
      }, 250);
    };
    await load();
  }

  (async function main() {
    let cfg;
    try { cfg = await api("/api/config"); }
    catch (e) { $("mode").textContent = "no access"; $("mode").className = "badge lost"; $("result").textContent = e.message; return; }
    const sel = $("s-builtin");
    for (const name of cfg.builtin_shapes) { const o = document.createElement("option"); o.value = o.textContent = name; sel.appendChild(o); }
    if (cfg.tile_url) L.tileLayer(cfg.tile_url, { maxZoom: 22, maxNativeZoom: 19 }).addTo(map);
    if (cfg.mode === "replay") await replayMode(cfg);
    else streamLoop();
  })();
})();
