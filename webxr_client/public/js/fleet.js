// The fleet console: every robot on the station's one map with its level, commander,
// link and battery, the requests of all, and a job clicked given to the robot chosen
// (confirmed; the station refuses it for a robot an operator holds); a request declined
// and a robot's level set from here, done by the robot by its own console's rules.
const token = new URLSearchParams(location.search).get("token") || "";
const headers = { Authorization: `Bearer ${token}` };
const canvas = document.getElementById("map");
const ctx = canvas.getContext("2d");
const COLOURS = ["#2a7fd4", "#d4772a", "#2aa35a", "#a32a9c", "#8a8a2a", "#2a9ca3"];
let doc = { robots: {}, nodes: [], jobs: [], requests: [] };
let view = { scale: 30, ox: 20, oy: 20 };

function colour(name) {
  const names = Object.keys(doc.robots).sort();
  return COLOURS[Math.max(0, names.indexOf(name)) % COLOURS.length];
}

function toScreen(x, y) { return [view.ox + x * view.scale, canvas.height - (view.oy + y * view.scale)]; }

function fit() {
  const pts = [...doc.nodes, ...doc.jobs].filter((n) => n.x !== undefined)
    .concat(Object.values(doc.robots).map((r) => ({ x: r.pose[0], y: r.pose[1] })));
  if (!pts.length) return;
  const xs = pts.map((p) => p.x), ys = pts.map((p) => p.y);
  const w = Math.max(1, Math.max(...xs) - Math.min(...xs)), h = Math.max(1, Math.max(...ys) - Math.min(...ys));
  view.scale = Math.min((canvas.width - 40) / w, (canvas.height - 40) / h);
  view.ox = 20 - Math.min(...xs) * view.scale;
  view.oy = 20 - Math.min(...ys) * view.scale;
}

function draw() {
  canvas.width = canvas.clientWidth || 800;
  canvas.height = canvas.clientHeight || 600;
  fit();
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  for (const n of doc.nodes) {
    const [x, y] = toScreen(n.x, n.y);
    ctx.fillStyle = n.kind === "object" ? "#c22" : colour(n.robot);
    const r = n.kind === "object" ? 5 : 2;
    ctx.fillRect(x - r, y - r, 2 * r, 2 * r);
    if (n.kind === "object") ctx.fillText(n.label || n.id, x + 6, y - 6);
  }
  for (const j of doc.jobs) {
    if (j.x === undefined) continue;
    const [x, y] = toScreen(j.x, j.y);
    ctx.strokeStyle = j.held_by ? colour(j.held_by) : "#777";
    ctx.beginPath();
    ctx.moveTo(x, y - 6); ctx.lineTo(x + 6, y); ctx.lineTo(x, y + 6); ctx.lineTo(x - 6, y); ctx.closePath();
    ctx.stroke();
  }
  for (const [name, r] of Object.entries(doc.robots)) {
    const [x, y] = toScreen(r.pose[0], r.pose[1]);
    ctx.fillStyle = r.lost ? "#999" : colour(name);
    ctx.beginPath(); ctx.arc(x, y, 8, 0, 2 * Math.PI); ctx.fill();
    ctx.fillStyle = "#000";
    ctx.fillText(`${name} L${r.level ?? "-"} ${r.commander ?? ""}`, x + 10, y + 4);
  }
}

function table() {
  const rows = Object.entries(doc.robots).sort().map(([name, r]) =>
    `<tr><td style="color:${colour(name)}">${name}</td><td>L${r.level ?? "-"}</td><td>${r.commander ?? "-"}</td>` +
    `<td>${r.lost ? "lost" : r.link ?? "-"}</td><td>${r.battery ?? "-"}</td><td>${r.job ?? ""}</td>` +
    `<td>${[1, 2, 3].map((l) => `<button data-robot="${name}" data-level="${l}">L${l}</button>`).join("")}</td></tr>`);
  document.getElementById("robots").innerHTML =
    "<tr><th>robot</th><th>level</th><th>commander</th><th>link</th><th>battery</th><th>job</th><th>set</th></tr>" +
    rows.join("");
  document.getElementById("requests").innerHTML = doc.requests.map((q) =>
    `<li><b>${q.robot}</b>: ${q.reason} <button data-robot="${q.robot}" data-request="${q.id}">decline</button></li>`)
    .join("") || "<li>none</li>";
  document.getElementById("count").textContent = `${Object.keys(doc.robots).length} robots`;
  const select = document.getElementById("robot-choice");
  const names = Object.keys(doc.robots).sort();
  if ([...select.options].map((o) => o.value).join() !== names.join()) {
    select.innerHTML = names.map((n) => `<option>${n}</option>`).join("");
  }
}

async function refresh() {
  try {
    const r = await fetch("/api/fleet", { headers });
    if (r.ok) { doc = await r.json(); draw(); table(); }
  } catch (e) { /* the station restarting: the next poll */ }
}

function allocate(robot, job, confirmed = window.confirm(`Give ${job} to ${robot}?`)) {
  if (!confirmed) return { status: 0, text: "not confirmed" };
  return post("/api/fleet/allocate", { robot, job, confirm: true }, `${job} given to ${robot}`);
}

async function post(path, body, said) {
  const r = await fetch(path, {
    method: "POST",
    headers: { ...headers, "Content-Type": "application/json" },
    body: JSON.stringify({ ...body, by: "fleet console" }),
  });
  const text = r.ok ? said : (await r.json()).detail;
  document.getElementById("said").textContent = text;
  await refresh();
  return { status: r.status, text };
}

function decline(robot, request) {
  return post("/api/fleet/answer", { robot, request, answer: "decline" }, `${robot}: request ${request} declined`);
}

function setLevel(robot, level, confirmed = window.confirm(`${robot} to level ${level}?`)) {
  if (!confirmed) return { status: 0, text: "not confirmed" };
  return post("/api/fleet/level", { robot, level, confirm: true }, `${robot} at level ${level}`);
}

document.getElementById("side").addEventListener("click", (ev) => {
  const b = ev.target.closest("button");
  if (!b) return;
  if (b.dataset.request) decline(b.dataset.robot, b.dataset.request);
  else if (b.dataset.level) setLevel(b.dataset.robot, Number(b.dataset.level));
});

canvas.addEventListener("click", (ev) => {
  const rect = canvas.getBoundingClientRect();
  const cx = ev.clientX - rect.left, cy = ev.clientY - rect.top;
  let best = null, bestD = 12;
  for (const j of doc.jobs) {
    if (j.x === undefined) continue;
    const [x, y] = toScreen(j.x, j.y);
    const d = Math.hypot(x - cx, y - cy);
    if (d < bestD) { best = j; bestD = d; }
  }
  if (best) allocate(document.getElementById("robot-choice").value, best.id);
});

// Where a job is drawn, in the page's CSS pixels (what a click there gives).
function where(job) {
  const j = doc.jobs.find((k) => k.id === job && k.x !== undefined);
  if (!j) return null;
  const rect = canvas.getBoundingClientRect(), [x, y] = toScreen(j.x, j.y);
  return { x: rect.left + x * rect.width / canvas.width, y: rect.top + y * rect.height / canvas.height };
}

window.fleet = { get doc() { return doc; }, allocate, decline, setLevel, refresh, where };
refresh();
setInterval(refresh, 1000);
