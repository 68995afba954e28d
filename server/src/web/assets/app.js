// The towline viewer: lists what the server hosts, draws one episode at the
// control rate from its server-sent frames, a training batch's episode by
// polling, or a replay file with play/pause and a time slider.

const COLORS = {
  obstacle: "rgb(70,110,170)",
  load: "rgb(150,95,45)",
  robot: "rgb(235,190,30)",
  path: "rgb(220,40,40)",
  localGoal: "rgb(255,140,0)",
  taut: "rgb(30,30,30)",
  slack: "rgb(150,150,150)",
};

const $ = (id) => document.getElementById(id);
const canvas = $("view");
const ctx = canvas.getContext("2d");

const state = {
  token: "",
  scene: null,
  frame: null,
  watching: null, // { kind: "episode"|"batch"|"replay", id, ... }
  abort: null,
  poll: null,
  replay: null,
  playing: null,
  playout: null, // the live episode's frames waiting to be drawn
  grids: null, // robot id whose grids are shown
};

function showError(message) {
  const e = $("error");
  e.textContent = message;
  e.hidden = !message;
}

async function api(path, options = {}) {
  const headers = { Authorization: `Bearer ${state.token}`, ...(options.headers || {}) };
  const response = await fetch(path, { ...options, headers });
  if (!response.ok) {
    let message = `${response.status} ${response.statusText}`;
    try {
      message = (await response.json()).error || message;
    } catch (_) { /* not JSON */ }
    throw new Error(message);
  }
  return response;
}

// ------------------------------------------------------------------ list

function listItem(label, selected, onClick) {
  const li = document.createElement("li");
  if (selected) li.className = "selected";
  const b = document.createElement("button");
  b.type = "button";
  b.textContent = label;
  b.addEventListener("click", onClick);
  li.append(b);
  return li;
}

function fillList(ul, items) {
  ul.replaceChildren(...(items.length ? items : [Object.assign(document.createElement("li"), { className: "empty", textContent: "none" })]));
}

async function refreshList() {
  if (!state.token) return;
  try {
    const listing = await (await api("/api/episodes")).json();
    const w = state.watching;
    fillList($("episodes"), listing.episodes.map((e) => listItem(
      `${e.id} · ${e.scenario} · ${e.robots} robots · ${e.end ? e.end : "tick " + e.tick}`,
      w && w.kind === "episode" && w.id === e.id,
      () => watchEpisode(e.id),
    )));
    fillList($("batches"), listing.batches.map((b) => listItem(
      `${b.id} · ${b.episodes} × ${b.robots} robots`,
      w && w.kind === "batch" && w.id === b.id,
      () => watchBatch(b.id, 0),
    )));
    if (!w) showError("");
  } catch (e) {
    showError(e.message);
  }
}

// ------------------------------------------------------------------ watching

function stop() {
  if (state.abort) state.abort.abort();
  if (state.poll) clearInterval(state.poll);
  if (state.playing) clearInterval(state.playing);
  if (state.playout) state.playout.stop();
  state.abort = state.poll = state.playing = state.playout = null;
  state.replay = null;
  state.grids = null;
  $("grids").hidden = true;
  $("replay-controls").hidden = true;
}

async function watchEpisode(id) {
  stop();
  state.watching = { kind: "episode", id };
  showError("");
  try {
    state.scene = await (await api(`/api/episodes/${id}/scene`)).json();
    state.frame = null;
    const abort = new AbortController();
    state.abort = abort;
    const response = await api(`/api/episodes/${id}/frames`, { signal: abort.signal });
    const playout = framePlayout((frame) => {
      const first = state.frame === null;
      state.frame = frame;
      render();
      if (first && state.openGrids !== undefined) showGrids(state.openGrids);
      else if (state.grids !== null && frame.tick % 5 === 0) showGrids(state.grids);
    });
    state.playout = playout;
    await readEvents(response.body, (frame) => playout.push(frame));
  } catch (e) {
    if (e.name !== "AbortError") showError(e.message);
  }
  refreshList();
}

// The server sends a watcher's frames a few at a time (two per write at
// 10 Hz); they are drawn spaced by their episode time, so the picture moves
// at the control rate. A backlog (an episode stepping faster than real time)
// skips to its newest frames.
function framePlayout(show) {
  const queue = [];
  let timer = null;
  const next = () => {
    timer = null;
    if (queue.length > 3) queue.splice(0, queue.length - 2);
    const frame = queue.shift();
    if (frame === undefined) return;
    show(frame);
    if (queue.length > 0) {
      const wait = Math.min(1000, Math.max(0, (queue[0].time - frame.time) * 1000));
      timer = setTimeout(next, wait);
    }
  };
  return {
    push(frame) {
      queue.push(frame);
      if (timer === null) next();
    },
    stop() {
      if (timer !== null) clearTimeout(timer);
      timer = null;
      queue.length = 0;
    },
  };
}

// Server-sent events over a fetch stream: `data:` lines, a blank line ends one.
async function readEvents(body, onData) {
  const reader = body.pipeThrough(new TextDecoderStream()).getReader();
  let buffer = "";
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buffer += value;
    let cut;
    while ((cut = buffer.indexOf("\n\n")) >= 0) {
      const block = buffer.slice(0, cut);
      buffer = buffer.slice(cut + 2);
      const data = block.split("\n").filter((l) => l.startsWith("data:")).map((l) => l.slice(5).trimStart()).join("\n");
      if (data) onData(JSON.parse(data));
    }
  }
}

function watchBatch(id, k) {
  stop();
  state.watching = { kind: "batch", id, episode: k };
  const tick = async () => {
    try {
      const b = await (await api(`/api/batches/${id}/episodes/${k}`)).json();
      state.scene = b.scene;
      state.frame = b.frame;
      render();
    } catch (e) {
      showError(e.message);
      clearInterval(state.poll);
    }
  };
  tick();
  state.poll = setInterval(tick, 100);
  refreshList();
}

// A replay's text (a file the user picked, or one the server recorded) read
// by the server into its scene and frames, shown at its last frame.
async function openReplay(readText) {
  stop();
  showError("");
  try {
    const text = await readText();
    const replay = await (await api("/api/replay", { method: "POST", body: text, headers: { "Content-Type": "application/x-ndjson" } })).json();
    state.watching = { kind: "replay", id: replay.episode };
    state.replay = replay;
    state.scene = replay.scene;
    const slider = $("slider");
    slider.max = String(replay.frames.length - 1);
    slider.value = String(replay.frames.length - 1);
    $("replay-controls").hidden = false;
    showReplayFrame(replay.frames.length - 1);
  } catch (e) {
    showError(e.message);
  }
}

function showReplayFrame(i) {
  state.frame = state.replay.frames[i];
  $("slider").value = String(i);
  render();
}

function togglePlay() {
  if (!state.replay) return;
  if (state.playing) {
    clearInterval(state.playing);
    state.playing = null;
    $("play").textContent = "play";
    return;
  }
  let i = Number($("slider").value);
  if (i >= state.replay.frames.length - 1) i = 0;
  $("play").textContent = "pause";
  state.playing = setInterval(() => {
    showReplayFrame(i);
    i += 1;
    if (i >= state.replay.frames.length) togglePlay();
  }, 100);
}

// ------------------------------------------------------------------ drawing

// The world → canvas mapping that fits the walls and obstacles, centred, y up.
function view() {
  const s = state.scene;
  let [x0, y0, x1, y1] = [0, 0, s.width, s.height];
  for (const r of s.fixed) {
    const c = Math.abs(Math.cos(r.pose.yaw)), n = Math.abs(Math.sin(r.pose.yaw));
    const hx = 0.5 * (r.length * c + r.width * n), hy = 0.5 * (r.length * n + r.width * c);
    [x0, y0, x1, y1] = [Math.min(x0, r.pose.x - hx), Math.min(y0, r.pose.y - hy), Math.max(x1, r.pose.x + hx), Math.max(y1, r.pose.y + hy)];
  }
  const margin = 10;
  const scale = Math.min((canvas.width - 2 * margin) / (x1 - x0), (canvas.height - 2 * margin) / (y1 - y0));
  const ox = 0.5 * (canvas.width - scale * (x1 - x0)) - scale * x0;
  const oy = 0.5 * (canvas.height + scale * (y1 - y0)) + scale * y0;
  return {
    scale,
    px: (x, y) => [ox + x * scale, oy - y * scale],
    world: (px, py) => [(px - ox) / scale, (oy - py) / scale],
  };
}

function rect(v, pose, length, width, fill, stroke) {
  const [cx, cy] = v.px(pose.x, pose.y);
  ctx.save();
  ctx.translate(cx, cy);
  ctx.rotate(-pose.yaw);
  ctx.fillStyle = fill;
  ctx.fillRect(-0.5 * length * v.scale, -0.5 * width * v.scale, length * v.scale, width * v.scale);
  if (stroke) {
    ctx.strokeStyle = stroke;
    ctx.strokeRect(-0.5 * length * v.scale, -0.5 * width * v.scale, length * v.scale, width * v.scale);
  }
  ctx.restore();
}

function render() {
  const s = state.scene;
  const f = state.frame;
  ctx.fillStyle = "#fff";
  ctx.fillRect(0, 0, canvas.width, canvas.height);
  if (!s) return;
  const v = view();
  for (const r of s.fixed) rect(v, r.pose, r.length, r.width, COLORS.obstacle);
  ctx.strokeStyle = COLORS.path;
  ctx.lineWidth = 2;
  ctx.beginPath();
  s.path.forEach(([x, y], i) => (i ? ctx.lineTo(...v.px(x, y)) : ctx.moveTo(...v.px(x, y))));
  ctx.stroke();
  ctx.beginPath();
  ctx.arc(...v.px(s.goal[0], s.goal[1]), s.goal_threshold * v.scale, 0, 2 * Math.PI);
  ctx.stroke();
  if (f) {
    ctx.fillStyle = COLORS.localGoal;
    ctx.beginPath();
    ctx.arc(...v.px(f.local_goal[0], f.local_goal[1]), 5, 0, 2 * Math.PI);
    ctx.fill();
    for (const r of f.robots) {
      ctx.strokeStyle = r.taut ? COLORS.taut : COLORS.slack;
      ctx.lineWidth = r.taut ? 2 : 1;
      ctx.beginPath();
      ctx.moveTo(...v.px(r.pose.x, r.pose.y));
      ctx.lineTo(...v.px(r.attachment[0], r.attachment[1]));
      ctx.stroke();
    }
    rect(v, f.load, s.load_size, s.load_size, COLORS.load);
    ctx.lineWidth = 1;
    for (const r of f.robots) {
      rect(v, r.pose, s.robot_length, s.robot_width, r.connected ? COLORS.robot : "rgb(200,200,200)", "rgba(0,0,0,0.6)");
      const nose = v.px(r.pose.x + 0.5 * s.robot_length * Math.cos(r.pose.yaw), r.pose.y + 0.5 * s.robot_length * Math.sin(r.pose.yaw));
      ctx.fillStyle = "#000";
      ctx.beginPath();
      ctx.arc(nose[0], nose[1], 3, 0, 2 * Math.PI);
      ctx.fill();
      const [lx, ly] = v.px(r.pose.x, r.pose.y);
      ctx.fillText(String(r.id), lx + 6, ly - 6);
    }
  }
  $("episode-id").textContent = state.watching ? state.watching.id + (state.watching.kind === "batch" ? ` / episode ${state.watching.episode}` : "") : "–";
  $("robot-count").textContent = f ? String(f.robots.length) : "–";
  $("tick").textContent = f ? String(f.tick) : "–";
  $("time").textContent = f ? `${f.time.toFixed(1)} s` : "–";
  $("load-speed").textContent = f ? `${f.metrics.avg_load_speed.toFixed(2)} m/s` : "–";
  $("end-cause").textContent = f && f.end ? f.end : "running";
}

async function showGrids(robot) {
  if (!state.watching || state.watching.kind !== "episode") return;
  try {
    const g = await (await api(`/api/episodes/${state.watching.id}/robots/${robot}/grids`)).json();
    state.grids = robot;
    $("grids-title").textContent = `robot ${robot}'s ego grids (${g.size} × ${g.size} cells of ${g.resolution} m, ahead up)`;
    const canvases = $("grids").querySelectorAll("canvas");
    g.cells.forEach((cells, c) => {
      const gc = canvases[c].getContext("2d");
      const px = canvases[c].width / g.size;
      gc.fillStyle = "#fff";
      gc.fillRect(0, 0, canvases[c].width, canvases[c].height);
      gc.fillStyle = [COLORS.load, COLORS.obstacle, COLORS.robot][c];
      for (let i = 0; i < cells.length; i++) {
        if (cells[i] === "1") gc.fillRect((i % g.size) * px, Math.floor(i / g.size) * px, px, px);
      }
    });
    $("grids").hidden = false;
  } catch (e) {
    showError(e.message);
  }
}

canvas.addEventListener("click", (event) => {
  if (!state.scene || !state.frame) return;
  const box = canvas.getBoundingClientRect();
  const [x, y] = view().world((event.clientX - box.left) * (canvas.width / box.width), (event.clientY - box.top) * (canvas.height / box.height));
  let best = null;
  for (const r of state.frame.robots) {
    const d = Math.hypot(r.pose.x - x, r.pose.y - y);
    if (d < 0.5 && (!best || d < best.d)) best = { id: r.id, d };
  }
  if (best) showGrids(best.id);
});

// ------------------------------------------------------------------ start

function connect(token) {
  state.token = token;
  sessionStorage.setItem("towline-token", token);
  refreshList();
}

$("login").addEventListener("submit", (e) => {
  e.preventDefault();
  connect($("token").value.trim());
});
$("replay-file").addEventListener("change", (e) => {
  const file = e.target.files[0];
  if (file) openReplay(() => file.text());
});
$("play").addEventListener("click", togglePlay);
$("slider").addEventListener("input", (e) => {
  if (state.replay) showReplayFrame(Number(e.target.value));
});

// `#token=…&episode=…` (what `towline demo` prints) logs in and opens an
// episode (`&grids=R` with robot R's ego grids); `&replay=ID` opens the
// replay the server recorded for it.
const params = new URLSearchParams(location.hash.slice(1));
if (params.get("grids") !== null) state.openGrids = Number(params.get("grids"));
const token = params.get("token") || sessionStorage.getItem("towline-token") || "";
if (token) {
  $("token").value = token;
  connect(token);
  if (params.get("episode")) watchEpisode(params.get("episode"));
  if (params.get("replay")) {
    const id = params.get("replay");
    openReplay(async () => (await api(`/api/episodes/${id}/replay`)).text());
  }
}
// Every 5 s: new episodes show within seconds, and 50 open pages list the
// server 10 times a second, not 25.
setInterval(refreshList, 5000);
render();
