// stmcl view: plays a snapped motion graph and lets a person steer it. No network, no libraries.
// Floor transforms are (θ, x0, z0) as in stmcl.pose: a point (x, z) goes to
// (c·x + s·z + x0, −s·x + c·z + z0), headings add θ; heading 0 faces +Z, 90° faces +X.
"use strict";
// The page's arrays: base64 of deflated bytes (stmcl.view): float32, or joint positions as steps in zigzag
// varints, each row but a segment's first (an edge's first frame, a hub's first pose) the difference from the
// row before (stmcl.view.pack_positions).
async function inflate(b64) {
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate"));
  return new Response(stream).arrayBuffer();
}
async function decodeArrays(arrays, quantized, shapes) {
  const out = {};
  for (const [name, b64] of Object.entries(arrays)) {
    const buf = await inflate(b64), q = quantized[name];
    if (!q) { out[name] = new Float32Array(buf); continue; }
    const bytes = new Uint8Array(buf), rows = shapes[name][0];
    const d = new Float64Array(shapes[name].reduce((a, b) => a * b, 1)), row = rows ? d.length / rows : 0;
    for (let i = 0, n = 0; n < d.length; n++) { // zigzag varints, 7 bits a byte, low first
      let z = 0, scale = 1, b;
      do { b = bytes[i++]; z += (b & 127) * scale; scale *= 128; } while (b & 128);
      d[n] = z % 2 ? -(z + 1) / 2 : z / 2;
    }
    const first = new Uint8Array(rows);
    for (const s of q.starts) if (s < rows) first[s] = 1;
    for (let r = 1; r < rows; r++) {
      if (first[r]) continue;
      for (let i = r * row, end = i + row; i < end; i++) d[i] += d[i - row];
    }
    const f = new Float32Array(d.length);
    for (let i = 0; i < d.length; i++) f[i] = d[i] * q.step;
    out[name] = f;
  }
  return out;
}
(async function () {
  const BLOB = JSON.parse(document.getElementById("stmcl-data").textContent);
  const D = BLOB.data;
  const A = await decodeArrays(BLOB.arrays, D.quantized || {}, D.shapes);
  const J = D.joints.length, H = D.height, FPS = D.fps, ROOT = D.root;
  const BODY = new Set(D.body);
  const bodyParents = D.parents.map((p, j) => (BODY.has(j) && BODY.has(p) ? p : -1)); // bones of body joints only
  const TAU = 2 * Math.PI;
  const wrap = (a) => ((a + Math.PI) % TAU + TAU) % TAU - Math.PI;
  const deg = (a) => (a * 180) / Math.PI;
  const rad = (a) => (a * Math.PI) / 180;
  const compose = (t1, t2) => {
    const c = Math.cos(t1[0]), s = Math.sin(t1[0]);
    return [t1[0] + t2[0], c * t2[1] + s * t2[2] + t1[1], -s * t2[1] + c * t2[2] + t1[2]];
  };
  const invert = (t) => {
    const c = Math.cos(t[0]), s = Math.sin(t[0]);
    return [-t[0], -(c * t[1] - s * t[2]), -(s * t[1] + c * t[2])];
  };

  // --- the graph's clips --------------------------------------------------------------------
  const edges = D.edges;
  // the edges that may follow an edge: those leaving its target hub (in order, as stmcl synth lists them);
  // the junction's alignment A(e, e') = arrive[e] · leave[e']⁻¹ (stmcl.synth.graph.junction_alignment)
  const outEdges = new Map();
  edges.forEach((e, n) => { if (!outEdges.has(e.from)) outEdges.set(e.from, []); outEdges.get(e.from).push(n); });
  for (const e of edges) e.succ = outEdges.get(e.to) || [];
  const junction = (e, k) => compose(edges[e].arrive, invert(edges[edges[e].succ[k]].leave));
  function framePose(arr, offset, f, joints) {
    const out = new Float32Array(joints * 3);
    out.set(arr.subarray((offset + f) * joints * 3, (offset + f + 1) * joints * 3));
    return out;
  }
  function nativeFrame(e, f) { // the floor frame (θ, x, z) of frame f of edge e, where the clip was recorded
    const k = (edges[e].offset + f) * J * 3 + ROOT * 3;
    return [A.heading[edges[e].offset + f], A.positions[k], A.positions[k + 2]];
  }
  const headEnd = (e) => A.heading[edges[e].offset + edges[e].frames - 1];

  // --- the player: edges with plain cuts, exactly as stmcl synth places them ------------------
  const player = {
    mode: "steer", playing: true, time: 0, speedFactor: 1,
    e: 0, P: [0, 0, 0], t: 0, hub: null, motion: null, selectedHub: null,
    command: { heading: 0, speed: D.typical_speed },
    history: [],
  };
  function startEdge(e) { // place edge e with its first frame at the origin, facing +Z
    player.e = e;
    player.P = invert(nativeFrame(e, 0));
    player.t = 0;
    player.hub = edges[e].from;
  }
  function choose(e) { // the out-edge whose end (and the best next one's) best matches the command
    const want = rad(player.command.heading), speed = player.command.speed;
    let best = -1, bestCost = Infinity;
    edges[e].succ.forEach((e1, k) => {
      const P1 = compose(player.P, junction(e, k));
      const c1 = Math.abs(wrap(P1[0] + headEnd(e1) - want));
      let c2 = Infinity;
      edges[e1].succ.forEach((e2, k2) => {
        const P2 = compose(P1, junction(e1, k2));
        c2 = Math.min(c2, Math.abs(wrap(P2[0] + headEnd(e2) - want)));
      });
      const cost = 0.5 * c1 + c2 + 0.6 * Math.abs(edges[e1].speed - speed) / H;
      if (cost < bestCost) { bestCost = cost; best = k; }
    });
    return best;
  }
  function advance(dt) {
    if (!player.playing || dt <= 0) return;
    player.time += dt;
    if (player.mode === "motion") {
      const m = player.motion;
      player.t = (player.t + dt) % Math.max((m.frames - 1) / m.fps, 1e-6);
      return;
    }
    if (player.mode === "hub") return;
    player.t += dt;
    let guard = 0;
    while (player.t >= edges[player.e].seconds && guard++ < 1000) {
      player.t -= edges[player.e].seconds;
      const e = player.e;
      if (player.mode === "edge") { startEdge(e); player.t = Math.min(player.t, edges[e].seconds); continue; }
      const k = choose(e);
      player.P = compose(player.P, junction(e, k));
      player.e = edges[e].succ[k];
      player.hub = edges[e].to;
      player.history.push(player.e);
      if (player.history.length > 64) player.history.shift();
    }
  }
  function currentPose() { // world joint positions [J·3] and the root's floor frame
    if (player.mode === "hub") {
      const h = D.hubs[player.selectedHub], pose = framePose(A.members, h.offset, 0, J);
      return { pose, frame: [0, pose[ROOT * 3], pose[ROOT * 3 + 2]], joints: J, parents: bodyParents };
    }
    if (player.mode === "motion") {
      const m = player.motion, arr = A[m.array], mj = m.joints.length;
      const f = Math.min(Math.floor(player.t * m.fps), m.frames - 1);
      const pose = framePose(arr, 0, f, mj);
      const r = m.root;
      return { pose, frame: [0, pose[r * 3], pose[r * 3 + 2]], joints: mj, parents: m.bodyParents };
    }
    const e = edges[player.e];
    const fl = Math.min(player.t * FPS, e.frames - 1);
    const f0 = Math.floor(fl), f1 = Math.min(f0 + 1, e.frames - 1), a = fl - f0;
    const p0 = A.positions.subarray((e.offset + f0) * J * 3), p1 = A.positions.subarray((e.offset + f1) * J * 3);
    const out = new Float32Array(J * 3);
    const c = Math.cos(player.P[0]), s = Math.sin(player.P[0]);
    for (let j = 0; j < J; j++) {
      const x = p0[j * 3] * (1 - a) + p1[j * 3] * a;
      const y = p0[j * 3 + 1] * (1 - a) + p1[j * 3 + 1] * a;
      const z = p0[j * 3 + 2] * (1 - a) + p1[j * 3 + 2] * a;
      out[j * 3] = c * x + s * z + player.P[1];
      out[j * 3 + 1] = y;
      out[j * 3 + 2] = -s * x + c * z + player.P[2];
    }
    const h0 = A.heading[e.offset + f0], h1 = A.heading[e.offset + f1];
    const heading = player.P[0] + h0 * (1 - a) + h1 * a;
    return { pose: out, frame: [heading, out[ROOT * 3], out[ROOT * 3 + 2]], joints: J, parents: bodyParents };
  }

  // --- rendering: canvas 2-D with a perspective camera ----------------------------------------
  const canvas = document.getElementById("view");
  const ctx = canvas.getContext("2d");
  const cam = { yaw: rad(35), pitch: rad(18), dist: 3.2 * H, target: [0, 0.5 * H + D.floor_y, 0] };
  const behind = document.getElementById("behind");
  let frames = 0;
  function resize() {
    const r = canvas.getBoundingClientRect(), dpr = window.devicePixelRatio || 1;
    canvas.width = Math.max(1, Math.round(r.width * dpr));
    canvas.height = Math.max(1, Math.round(r.height * dpr));
  }
  function camera() {
    const cp = Math.cos(cam.pitch);
    const eye = [cam.target[0] + cam.dist * cp * Math.sin(cam.yaw), cam.target[1] + cam.dist * Math.sin(cam.pitch),
      cam.target[2] + cam.dist * cp * Math.cos(cam.yaw)];
    let f = [cam.target[0] - eye[0], cam.target[1] - eye[1], cam.target[2] - eye[2]];
    const n = Math.hypot(...f); f = f.map((v) => v / n);
    let r = [f[2], 0, -f[0]]; const rn = Math.hypot(...r); r = r.map((v) => v / rn); // f × up, flipped: right
    r = [-r[0], -r[1], -r[2]];
    const u = [r[1] * f[2] - r[2] * f[1], r[2] * f[0] - r[0] * f[2], r[0] * f[1] - r[1] * f[0]];
    const focal = 0.9 * Math.min(canvas.width, canvas.height * 1.4);
    return { eye, f, r, u, focal, cx: canvas.width / 2, cy: canvas.height / 2 };
  }
  function project(C, x, y, z) {
    const v = [x - C.eye[0], y - C.eye[1], z - C.eye[2]];
    const depth = v[0] * C.f[0] + v[1] * C.f[1] + v[2] * C.f[2];
    if (depth < 0.05 * H) return null;
    const sx = v[0] * C.r[0] + v[1] * C.r[1] + v[2] * C.r[2];
    const sy = v[0] * C.u[0] + v[1] * C.u[1] + v[2] * C.u[2];
    return [C.cx + (C.focal * sx) / depth, C.cy - (C.focal * sy) / depth, depth];
  }
  function line(C, a, b, width, color) {
    const p = project(C, ...a), q = project(C, ...b);
    if (!p || !q) return;
    ctx.strokeStyle = color; ctx.lineWidth = width;
    ctx.beginPath(); ctx.moveTo(p[0], p[1]); ctx.lineTo(q[0], q[1]); ctx.stroke();
  }
  function niceStep(x) {
    const p = Math.pow(10, Math.floor(Math.log10(x))), m = x / p;
    return (m < 2 ? 1 : m < 5 ? 2 : 5) * p;
  }
  function drawFloor(C) {
    const y = D.floor_y, step = niceStep(0.5 * H), n = 14;
    const gx = Math.round(cam.target[0] / step) * step, gz = Math.round(cam.target[2] / step) * step;
    for (let i = -n; i <= n; i++) {
      const w = i === 0 ? 1.2 : 0.6, col = "rgba(140,155,175,0.28)";
      line(C, [gx + i * step, y, gz - n * step], [gx + i * step, y, gz + n * step], w, col);
      line(C, [gx - n * step, y, gz + i * step], [gx + n * step, y, gz + i * step], w, col);
    }
  }
  function drawSkeleton(C, pose, parents, joints, color, widthScale, shadow) {
    const y0 = D.floor_y, bones = [];
    for (let j = 0; j < joints; j++) {
      const p = parents[j];
      if (p < 0) continue;
      const a = [pose[p * 3], pose[p * 3 + 1], pose[p * 3 + 2]], b = [pose[j * 3], pose[j * 3 + 1], pose[j * 3 + 2]];
      if (shadow) line(C, [a[0], y0, a[2]], [b[0], y0, b[2]], 6 * widthScale, "rgba(0,0,0,0.35)");
      const m = project(C, (a[0] + b[0]) / 2, (a[1] + b[1]) / 2, (a[2] + b[2]) / 2);
      if (m) bones.push([m[2], a, b]);
    }
    bones.sort((u, v) => v[0] - u[0]);
    ctx.lineCap = "round";
    for (const [depth, a, b] of bones) line(C, a, b, Math.max(1.5, (C.focal * 0.035 * H * widthScale) / depth), color);
  }
  function arrow(C, x, z, heading, len, color) {
    const y = D.floor_y + 0.005 * H, hx = Math.sin(heading), hz = Math.cos(heading);
    const tip = [x + hx * len, y, z + hz * len];
    line(C, [x, y, z], tip, 3, color);
    for (const side of [-1, 1]) {
      const a = heading + Math.PI + side * 0.45;
      line(C, tip, [tip[0] + Math.sin(a) * 0.2 * len, y, tip[2] + Math.cos(a) * 0.2 * len], 3, color);
    }
  }
  let trail = [];
  function render(cur, s) { // the pose of this frame and state(cur)
    frames++;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    const g = ctx.createLinearGradient(0, 0, 0, canvas.height);
    g.addColorStop(0, "#2a3140"); g.addColorStop(1, "#101317");
    ctx.fillStyle = g; ctx.fillRect(0, 0, canvas.width, canvas.height);
    if (document.getElementById("follow").checked || player.mode === "hub") {
      const k = 0.15;
      cam.target[0] += (cur.frame[1] - cam.target[0]) * k;
      cam.target[2] += (cur.frame[2] - cam.target[2]) * k;
    }
    if (behind.checked && player.mode !== "hub") {  // the eye at −(sin h, cos h): behind a character facing h
      cam.yaw += wrap(cur.frame[0] + Math.PI - cam.yaw) * 0.08;
    }
    const C = camera();
    drawFloor(C);
    if (player.mode === "motion") {
      const m = player.motion, arr = A[m.array], mj = m.joints.length, r = m.root;
      for (let f = 1; f < m.frames; f++) {
        const a = (f - 1) * mj * 3 + r * 3, b = f * mj * 3 + r * 3;
        line(C, [arr[a], D.floor_y, arr[a + 2]], [arr[b], D.floor_y, arr[b + 2]], 2, "rgba(90,200,255,0.7)");
      }
    } else if (player.mode === "steer" || player.mode === "edge") {
      trail.push([cur.frame[1], cur.frame[2]]);
      if (trail.length > 600) trail.shift();
      for (let i = 1; i < trail.length; i++) {
        line(C, [trail[i - 1][0], D.floor_y, trail[i - 1][1]], [trail[i][0], D.floor_y, trail[i][1]], 2, "rgba(90,200,255,0.45)");
      }
    }
    if (player.mode === "hub") {
      const h = D.hubs[player.selectedHub];
      for (let k = 1; k < h.count; k++) {
        drawSkeleton(C, framePose(A.members, h.offset, k, J), bodyParents, J, `hsla(${(k * 47) % 360},70%,65%,0.45)`, 0.5, false);
      }
      drawSkeleton(C, cur.pose, cur.parents, cur.joints, "#ffd27a", 1, true);
    } else {
      drawSkeleton(C, cur.pose, cur.parents, cur.joints, "#e9eef7", 1, true);
    }
    if (player.mode === "steer") {
      arrow(C, cur.frame[1], cur.frame[2], rad(player.command.heading), 0.7 * H, "#ff9f1c");
      arrow(C, cur.frame[1], cur.frame[2], cur.frame[0], 0.5 * H, "#3ddcff");
    }
    ctx.fillStyle = "#d8dde6"; ctx.font = `${Math.round(13 * (window.devicePixelRatio || 1))}px system-ui, sans-serif`;
    const lines = [`${player.mode}  t = ${s.time.toFixed(2)} s`];
    if (player.mode === "steer" || player.mode === "edge") {
      const e = edges[player.e];
      lines.push(`edge ${e.id} (${e.clip} ${e.start}–${e.end}), hub ${s.hub}`);
    }
    if (player.mode === "steer") {
      lines.push(`command (orange): heading ${player.command.heading.toFixed(0)}°, speed ${player.command.speed.toFixed(0)} units/s`);
      lines.push(`actual (blue):    heading ${s.heading.toFixed(0)}°, speed ${s.speed.toFixed(0)} units/s`);
    }
    if (player.mode === "hub") lines.push(`hub ${D.hubs[player.selectedHub].hub}: common pose and ${D.hubs[player.selectedHub].count - 1} members`);
    if (player.mode === "motion") lines.push(`${player.motion.name}: frame ${Math.floor(player.t * player.motion.fps)} of ${player.motion.frames}`);
    lines.forEach((t, i) => ctx.fillText(t, 12, 22 + i * 18 * (window.devicePixelRatio || 1)));
  }

  // --- state for people and machines ------------------------------------------------------------
  const pace = { time: null, x: 0, z: 0, speed: 0 };  // the root's ground speed over the last ~0.25 s of play
  function actualSpeed(cur) {
    const dt = player.time - pace.time;
    if (pace.time === null || dt < 0 || dt > 1.0) Object.assign(pace, { time: player.time, x: cur.frame[1], z: cur.frame[2] });
    else if (dt >= 0.25) {
      pace.speed = Math.hypot(cur.frame[1] - pace.x, cur.frame[2] - pace.z) / dt;
      Object.assign(pace, { time: player.time, x: cur.frame[1], z: cur.frame[2] });
    }
    return pace.speed;
  }
  function state(cur = currentPose()) {
    const e = player.mode === "steer" || player.mode === "edge" ? edges[player.e].id : null;
    return { time: player.time, hub: player.mode === "hub" ? D.hubs[player.selectedHub].hub : player.hub, edge: e,
      heading: e === null ? null : deg(wrap(cur.frame[0])), position: [cur.frame[1], cur.frame[2]], mode: player.mode,
      speed: actualSpeed(cur), playing: player.playing, command: { ...player.command }, frames,
      camera: { yaw: deg(wrap(cam.yaw)), behind: behind.checked } };
  }
  function steer(headingDeg, speed) {
    player.command.heading = deg(wrap(rad(headingDeg)));
    if (speed !== undefined && speed !== null) player.command.speed = Math.max(0, speed);
    if (player.mode !== "steer") setMode("steer");
  }

  // --- panels ---------------------------------------------------------------------------------
  const modeSel = document.getElementById("mode");
  const modes = [["steer", "steering (arrow keys)"], ["edge", "one edge"], ["hub", "a hub's members"]];
  D.motions.forEach((m, i) => modes.push([`motion:${i}`, `motion: ${m.name}`]));
  for (const [v, label] of modes) { const o = document.createElement("option"); o.value = v; o.textContent = label; modeSel.appendChild(o); }
  function setMode(m) {
    if (m.startsWith("motion:")) {
      player.motion = D.motions[Number(m.slice(7))];
      const body = new Set(player.motion.body);
      player.motion.bodyParents = player.motion.parents.map((p, j) => (body.has(j) && body.has(p) ? p : -1));
      player.mode = "motion"; player.t = 0;
    } else {
      if (m === "hub" && player.selectedHub === null) player.selectedHub = 0;
      if ((m === "steer" || m === "edge") && player.mode !== "steer" && player.mode !== "edge") startEdge(player.e);
      player.mode = m;
    }
    player.time = 0; trail = [];
    modeSel.value = player.mode === "motion" ? m : player.mode;
    highlight();
  }
  modeSel.addEventListener("change", () => setMode(modeSel.value));
  const title = document.getElementById("title"), summary = document.getElementById("summary");
  title.textContent = title.title = `stmcl view: ${D.run}`;  // cut short in a narrow header: whole on hover
  summary.textContent = summary.title =
    `${D.summary.hubs ?? D.hubs.length} hubs, ${D.summary.edges ?? edges.length} edges, ${FPS} fps` +
    (D.summary.coverage != null ? `, coverage ${(100 * D.summary.coverage).toFixed(1)} %` : "");
  const playBtn = document.getElementById("play");
  function togglePlay() { player.playing = !player.playing; playBtn.textContent = player.playing ? "pause" : "play"; }
  playBtn.addEventListener("click", togglePlay);
  document.getElementById("speed").addEventListener("change", (ev) => { player.speedFactor = Number(ev.target.value); });
  const scrub = document.getElementById("scrub");
  scrub.addEventListener("input", () => {
    const u = Number(scrub.value) / 1000;
    if (player.mode === "motion") player.t = u * (player.motion.frames - 1) / player.motion.fps;
    else if (player.mode === "edge") player.t = u * edges[player.e].seconds;
  });

  const svg = document.getElementById("graph"), NS = "http://www.w3.org/2000/svg";
  const hubIds = [...new Set(edges.flatMap((e) => [e.from, e.to]))].sort((a, b) => a - b);
  const hubPos = {};
  hubIds.forEach((h, i) => {
    const a = (TAU * i) / hubIds.length - Math.PI / 2;
    hubPos[h] = [200 + 160 * Math.cos(a), 200 + 160 * Math.sin(a)];
  });
  const groups = new Map();
  edges.forEach((e, i) => { const k = `${e.from}-${e.to}`; if (!groups.has(k)) groups.set(k, []); groups.get(k).push(i); });
  const edgeEls = [];
  for (const [k, list] of groups) {
    const [a, b] = k.split("-").map(Number), p = hubPos[a], q = hubPos[b];
    const el = document.createElementNS(NS, "path");
    let d;
    if (a === b) {
      const dx = p[0] - 200, dy = p[1] - 200, n = Math.hypot(dx, dy) || 1, ox = (dx / n) * 18, oy = (dy / n) * 18;
      d = `M${p[0]},${p[1]} C${p[0] + ox * 2 - oy},${p[1] + oy * 2 + ox} ${p[0] + ox * 2 + oy},${p[1] + oy * 2 - ox} ${p[0]},${p[1]}`;
    } else {
      const mx = (p[0] + q[0]) / 2, my = (p[1] + q[1]) / 2, nx = -(q[1] - p[1]), ny = q[0] - p[0], n = Math.hypot(nx, ny) || 1;
      d = `M${p[0]},${p[1]} Q${mx + (nx / n) * 22},${my + (ny / n) * 22} ${q[0]},${q[1]}`;
    }
    el.setAttribute("d", d);
    el.setAttribute("class", "edge");
    el.setAttribute("stroke-width", String(1 + 1.5 * Math.log2(list.length)));
    const tt = document.createElementNS(NS, "title");
    tt.textContent = `hub ${a} → hub ${b}: ${list.length} edge${list.length > 1 ? "s" : ""} (click: play the next)`;
    el.appendChild(tt);
    let next = 0;
    el.addEventListener("click", () => { startEdge(list[next++ % list.length]); setMode("edge"); });
    svg.appendChild(el);
    edgeEls.push([el, new Set(list)]);
  }
  const hubEls = {};
  for (const h of hubIds) {
    const [x, y] = hubPos[h], entry = D.hubs.findIndex((m) => m.hub === h);
    const c = document.createElementNS(NS, "circle");
    const members = entry >= 0 ? D.hubs[entry].count - 1 : 0;
    c.setAttribute("cx", x); c.setAttribute("cy", y); c.setAttribute("r", String(6 + Math.sqrt(members)));
    c.setAttribute("class", "hub");
    const tt = document.createElementNS(NS, "title");
    tt.textContent = `hub ${h}: ${members} members (click: show them in the common pose)`;
    c.appendChild(tt);
    c.addEventListener("click", () => { if (entry >= 0) { player.selectedHub = entry; setMode("hub"); } });
    svg.appendChild(c);
    const t = document.createElementNS(NS, "text");
    t.setAttribute("x", x + 9); t.setAttribute("y", y - 8); t.textContent = String(h);
    svg.appendChild(t);
    hubEls[h] = c;
  }
  const info = document.getElementById("graph-info");
  function highlight() {
    const curHub = state().hub;
    for (const [h, el] of Object.entries(hubEls)) {
      el.classList.toggle("current", Number(h) === curHub && player.mode !== "hub");
      el.classList.toggle("selected", player.mode === "hub" && D.hubs[player.selectedHub].hub === Number(h));
    }
    for (const [el, set] of edgeEls) el.classList.toggle("current", (player.mode === "steer" || player.mode === "edge") && set.has(player.e));
    if (player.mode === "hub") {
      const h = D.hubs[player.selectedHub];
      const more = h.members.length > 12 ? `; … ${h.members.length - 12} more` : "";
      info.textContent = `hub ${h.hub}, ${h.members.length} members (thin, aligned to the medoid) in the common pose ` +
        `(gold): ${h.members.slice(0, 12).join("; ")}${more}`;
    } else if (player.mode === "steer" || player.mode === "edge") {
      const e = edges[player.e];
      info.textContent = `edge ${e.id}: hub ${e.from} → ${e.to}, ${e.clip} frames ${e.start}–${e.end} (${e.seconds.toFixed(2)} s)`;
    } else info.textContent = "";
    for (const row of clipRows) row.tr.classList.toggle("current", (player.mode === "steer" || player.mode === "edge") && row.name === edges[player.e].clip);
  }

  const ov = document.getElementById("overview");
  if (D.overview && D.overview.png) {
    const o = D.overview, total = o.clip_starts[o.clip_starts.length - 1];
    const img = document.createElement("img");
    img.src = `data:image/png;base64,${o.png}`;
    img.alt = "distance overview";
    const wrapDiv = document.createElement("div"); wrapDiv.style.position = "relative";
    wrapDiv.appendChild(img);
    for (const s of o.clip_starts.slice(1, -1)) {
      for (const vertical of [true, false]) {
        const t = document.createElement("div"); t.className = "tick";
        const pct = `${(100 * s) / total}%`;
        Object.assign(t.style, vertical ? { left: pct, top: 0, width: "1px", height: "100%" } : { top: pct, left: 0, height: "1px", width: "100%" });
        wrapDiv.appendChild(t);
      }
    }
    const hover = document.createElement("div"); hover.className = "note hover";
    hover.textContent = `${o.frames_per_pixel} frame${o.frames_per_pixel > 1 ? "s" : ""} per pixel (minimum of each block); hover for clips`;
    const clipAt = (frame) => {
      let c = 0; while (c + 1 < o.clip_starts.length - 1 && o.clip_starts[c + 1] <= frame) c++;
      return `${D.clips[c].name} @ ${frame - o.clip_starts[c]}`;
    };
    img.addEventListener("mousemove", (ev) => {
      const r = img.getBoundingClientRect();
      const col = Math.floor(((ev.clientX - r.left) / r.width) * total), row = Math.floor(((ev.clientY - r.top) / r.height) * total);
      hover.textContent = `row ${clipAt(row)} × column ${clipAt(col)}`;
    });
    ov.appendChild(wrapDiv); ov.appendChild(hover);
  } else {
    ov.textContent = D.overview && D.overview.error ? D.overview.error :
      "no distance overview in this run (matched with --images none)";
    ov.className = "note";
  }
  const tbody = document.querySelector("#clips tbody"), clipRows = [];
  for (const c of D.clips) {
    const tr = document.createElement("tr");
    tr.innerHTML = `<td></td><td>${c.seconds.toFixed(1)}</td><td>${c.edges.length}</td>`;
    tr.firstChild.textContent = c.name;
    if (!c.edges.length) { tr.className = "unused"; tr.title = "no edge of the graph comes from this clip"; }
    tr.addEventListener("click", () => { if (c.edges.length) { startEdge(c.edges[0]); setMode("edge"); } });
    tbody.appendChild(tr);
    clipRows.push({ tr, name: c.name });
  }

  // --- input ----------------------------------------------------------------------------------
  function steerKey(what) {
    // +heading turns the character to its own left (heading 0 faces +Z, 90° faces +X: counter-clockwise seen
    // from above, Y up), as synth's headings do
    if (what === "left") steer(player.command.heading + 30);
    else if (what === "right") steer(player.command.heading - 30);
    else if (what === "faster") steer(player.command.heading, player.command.speed + 0.25 * H);
    else if (what === "slower") steer(player.command.heading, player.command.speed - 0.25 * H);
  }
  document.querySelectorAll("#steer button").forEach((b) => b.addEventListener("click", () => steerKey(b.dataset.steer)));
  window.addEventListener("keydown", (ev) => {
    const k = { ArrowLeft: "left", ArrowRight: "right", ArrowUp: "faster", ArrowDown: "slower" }[ev.key];
    if (k) { steerKey(k); ev.preventDefault(); } else if (ev.key === " ") { togglePlay(); ev.preventDefault(); }
    else if (ev.key === "c") behind.checked = !behind.checked;
  });
  let drag = null;
  canvas.addEventListener("mousedown", (ev) => { drag = [ev.clientX, ev.clientY]; });
  window.addEventListener("mouseup", () => { drag = null; });
  window.addEventListener("mousemove", (ev) => {
    if (!drag) return;
    cam.yaw -= (ev.clientX - drag[0]) * 0.008;
    cam.pitch = Math.min(1.45, Math.max(0.03, cam.pitch + (ev.clientY - drag[1]) * 0.006));
    drag = [ev.clientX, ev.clientY];
  });
  canvas.addEventListener("wheel", (ev) => {
    cam.dist = Math.min(40 * H, Math.max(0.6 * H, cam.dist * Math.exp(ev.deltaY * 0.001)));
    ev.preventDefault();
  }, { passive: false });

  // --- the loop: simulation time follows wall time (times the speed), never the frame count ----
  let last = null, highlightAt = 0;
  function tick(now) {
    if (last !== null) advance(Math.min(0.25, (now - last) / 1000) * player.speedFactor);
    last = now;
    const cur = currentPose();
    render(cur, state(cur));
    if (now - highlightAt > 200) {
      highlightAt = now; highlight();
      if (player.mode === "edge") scrub.value = String(Math.round((1000 * player.t) / edges[player.e].seconds));
      else if (player.mode === "motion") scrub.value = String(Math.round((1000 * player.t * player.motion.fps) / Math.max(player.motion.frames - 1, 1)));
      scrub.disabled = !(player.mode === "edge" || player.mode === "motion");
    }
    requestAnimationFrame(tick);
  }
  window.addEventListener("resize", resize);
  resize();
  // the graph's components (parts that do not join): start in the one that moves most, switch with the list
  const components = D.components || [];
  const pick = document.getElementById("component");
  for (const c of components) {
    const o = document.createElement("option");
    o.value = String(c.first_edge); o.textContent = c.label;
    pick.appendChild(o);
  }
  document.getElementById("component-label").hidden = components.length < 2;
  pick.addEventListener("change", () => {
    const e = Number(pick.value), m = player.mode;
    startEdge(e);
    player.command.heading = deg(wrap(nativeFrame(e, 0)[0] + player.P[0]));
    setMode(m === "motion" ? "edge" : m);
  });
  const first = D.start_edge || 0;
  if (components.length) pick.value = String(components.find((c) => c.first_edge === first) ? first : components[0].first_edge);
  startEdge(first);
  player.command.heading = deg(wrap(nativeFrame(first, 0)[0] + player.P[0]));
  window.stmclViewer = { state, steer, setMode, pause: () => { if (player.playing) togglePlay(); },
    play: () => { if (!player.playing) togglePlay(); }, ready: true, data: { edges: edges.length, hubs: D.hubs.length }, component: (e) => edges[e].component,
    // what the page decoded, for tests: an array's values and a junction's alignment A(e, succ[k])
    values: (name, from, count) => Array.from(A[name].subarray(from, from + count)), junction };
  requestAnimationFrame(tick);
})().catch((err) => {
  const box = document.getElementById("summary");
  if (box) box.textContent = `this page could not start: ${err && err.message ? err.message : err}`;
  window.stmclViewer = { ready: false, error: String(err && err.message ? err.message : err) };
  throw err;
});
