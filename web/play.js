// The play page's own script, loaded before viser's client (see server/app.py).
// It steers the person's herder over our websocket (/ws/play/...): held keys (W A S D and the
// arrows), a pressed pointer on the field (the herder follows it), or a gamepad's left stick.
// It swallows those keys and the canvas's pointer and wheel events in the capture phase, so
// viser's camera never moves (play.css hides viser's own panel), and draws the heads-up
// display and the message panel from the server's status. A lost connection is retried on its
// own; a page whose seat was opened in another tab stops, and says so; a link that no longer
// opens a session goes back to the study link it came from (?back=), or says so in plain words.
// It pings once a second; the server's pong may carry an id, echoed at once, by which the
// server times the round trip on its own clock (and records it in a running trial).
// On a touch screen (a coarse pointer) its texts speak of touching, not of keys; on a view
// taller than wide (a phone held upright) the server turns the field a quarter turn, and the
// keys, the stick and the pointer follow the view ("view": up, centre). The colours' words
// come from the server (server/scene.py's COLOURS), so the texts name what is drawn.
(function () {
  "use strict";
  const params = new URLSearchParams(location.search);
  const sid = location.pathname.split("/").filter(Boolean).pop();
  const watching = location.pathname.startsWith("/watch/");  // the experimenter: no input
  const seat = watching ? null : Number(params.get("seat") || 0);
  const back = (params.get("back") || "").startsWith("/study/") ? params.get("back") : null;
  // This page's own id: a seat has one page, the newest (a reload is a new page). Its viser
  // socket carries it too: the server's redirect gives viser's address as a path, made here
  // into a ws:// address on the host this page came from, before viser's client reads it.
  const tab = Array.from(crypto.getRandomValues(new Uint8Array(12)),
    (b) => b.toString(16).padStart(2, "0")).join("");
  const wsScheme = location.protocol === "https:" ? "wss" : "ws";
  if (params.get("websocket")) {
    const given = new URL(params.get("websocket"), location.href);
    const viserUrl = new URL(`${wsScheme}://${location.host}${given.pathname}${given.search}`);
    if (!watching) viserUrl.searchParams.set("tab", tab);
    params.set("websocket", viserUrl.href);
    history.replaceState(history.state, "", `${location.pathname}?${params}`);
  }
  // The game keys (code → direction) and the events' bounds are the server's (its first
  // message, "input": herding/inputs.py), never a copy of the page's own.
  const INPUT = () => state.input || { keys: {}, pointer_bound_m: 0, stick_bound: 0 };
  const gameKey = (code) => Object.prototype.hasOwnProperty.call(INPUT().keys, code);
  // Keys viser's camera listens to, swallowed so the view stays put.
  const CAMERA_KEYS = new Set(["KeyQ", "KeyE", "KeyR", "KeyF", "PageUp", "PageDown", "ShiftLeft",
    "ShiftRight", "ControlLeft", "ControlRight"]);
  const GAMEPAD_EPS = 0.01;
  // A touch screen: a coarse primary pointer, or touch with no fine pointer at all.
  const touch = matchMedia("(pointer: coarse)").matches ||
    (navigator.maxTouchPoints > 0 && !matchMedia("(any-pointer: fine)").matches);

  const state = {
    seat, tab, status: null, view: null, connected: false, sent: 0, errors: [], ended: null,
    heldCodes: new Set(), heldDirections: new Set(),
    pointerDown: false, stick: [0, 0], lastPong: null, gone: false, retries: 0,
    rtt: null, pongs: 0,  // the last round trip as this page timed it, ms; pongs received
    touch, sceneWorkers: 0, sceneStopped: false,  // viser's workers made; stopped (ended)
  };
  window.herding = state;  // for the experimenter's console and the browser tests

  // viser keeps its scene socket in a worker, which asks to reconnect every second: the
  // workers are kept here, and stopped once this page has ended (replaced, or its session
  // closed), so a page nobody plays in any more stops knocking.
  const scenes = [];
  const NativeWorker = window.Worker;
  if (NativeWorker) {
    window.Worker = class extends NativeWorker {
      constructor(...args) { super(...args); scenes.push(this); state.sceneWorkers += 1; }
    };
  }
  function stopScene() {
    scenes.splice(0).forEach((w) => w.terminate());
    state.sceneStopped = true;
  }

  // A watch page follows its participant to the end of their run: once its session has
  // ended, it asks for the live sessions (the experimenter's token) every 2 s, and opens the
  // next one of the same participant (a study's next part) as soon as there is one.
  const token = params.get("token") || "";
  const staff = (url) => fetch(url, { headers: { Authorization: "Bearer " + token } })
    .then((r) => (r.ok ? r.json() : null)).catch(() => null);
  let watched = null;  // the watched session's participants
  if (watching) staff(`/api/sessions/${sid}`).then((s) => { if (s) watched = s.participants; });
  let following = null;
  function follow() {
    if (following) return;
    following = setInterval(async () => {
      const list = watched ? await staff("/api/sessions") : null;
      const next = (list || []).find((x) => x.id !== sid && x.state !== "done" &&
        x.participants.some((p) => watched.includes(p)));
      if (next) { clearInterval(following); location.replace(`/watch/${next.id}?token=${encodeURIComponent(token)}`); }
    }, 2000);
  }

  let ws = null;
  const stamp = () => performance.timeOrigin + performance.now();
  function send(obj) {
    if (watching && obj.type !== "hello") return;
    if (ws && ws.readyState === WebSocket.OPEN) {
      ws.send(JSON.stringify(obj));
      state.sent += 1;
      fold(obj);
    }
  }

  // ---------------------------------------------------------------- keyboard
  // The view's up and right, as world directions (the field may be shown turned).
  function axes() {
    const up = (state.view && state.view.up) || [0, 1];
    return { up, right: [up[1], -up[0]] };
  }
  const SCREEN = { up: [0, 1], down: [0, -1], left: [-1, 0], right: [1, 0] };
  function worldDirection(d) {  // a direction on the screen, as the world's (the key sent)
    const { up, right } = axes();
    const [sx, sy] = SCREEN[d];
    const w = [sx * right[0] + sy * up[0], sx * right[1] + sy * up[1]];
    return Object.keys(SCREEN).find((k) => SCREEN[k][0] === Math.round(w[0]) && SCREEN[k][1] === Math.round(w[1]));
  }
  function directionsFrom(codes) {
    const out = new Set();
    codes.forEach((c) => out.add(worldDirection(INPUT().keys[c])));
    return out;
  }
  function updateKeys() {
    const now = directionsFrom(state.heldCodes);
    const t = stamp();
    now.forEach((d) => { if (!state.heldDirections.has(d)) send({ type: "key", key: d, down: true, t }); });
    state.heldDirections.forEach((d) => { if (!now.has(d)) send({ type: "key", key: d, down: false, t }); });
    state.heldDirections = now;
  }
  function swallow(e) { e.preventDefault(); e.stopImmediatePropagation(); }
  window.addEventListener("keydown", (e) => {
    if (e.target && (e.target.tagName === "INPUT" || e.target.tagName === "TEXTAREA")) return;
    if (gameKey(e.code)) {
      swallow(e);
      if (!e.repeat) { state.heldCodes.add(e.code); updateKeys(); }
    } else if (e.code === "Space" || e.code === "Enter") {
      swallow(e);
      if (!e.repeat) send({ type: "start" });
    } else if (CAMERA_KEYS.has(e.code)) {
      swallow(e);
    }
  }, true);
  window.addEventListener("keyup", (e) => {
    if (gameKey(e.code)) { swallow(e); state.heldCodes.delete(e.code); updateKeys(); }
    else if (CAMERA_KEYS.has(e.code) || e.code === "Space" || e.code === "Enter") swallow(e);
  }, true);
  function releaseAll() {
    state.heldCodes.clear();
    state.heldDirections.clear();
    state.pointerDown = false;
    send({ type: "release", t: stamp() });
  }
  window.addEventListener("blur", releaseAll);
  document.addEventListener("visibilitychange", () => { if (document.hidden) releaseAll(); });

  // ---------------------------------------------------------------- pointer
  function onCanvas(e) { return e.target && e.target.tagName === "CANVAS"; }
  function toWorld(e) {
    const r = e.target.getBoundingClientRect();
    const v = state.view;
    if (!v || !v.height || r.width <= 0 || r.height <= 0) return null;
    const nx = ((e.clientX - r.left) / r.width) * 2 - 1;
    const ny = 1 - ((e.clientY - r.top) / r.height) * 2;
    const halfH = v.height * Math.tan(v.fov / 2);
    const b = INPUT().pointer_bound_m, clamp = (x) => Math.max(-b, Math.min(b, x));
    const sx = nx * halfH * (r.width / r.height), sy = ny * halfH;
    const { up, right } = axes();
    const c = v.centre || [0, v.centre_y || 0];
    return [clamp(c[0] + sx * right[0] + sy * up[0]), clamp(c[1] + sx * right[1] + sy * up[1])];
  }
  // A move is sent as it happens, at most one per POINTER_GAP_MS (a faster pointer's moves
  // wait for the next pump below): within the server's 240 messages/s (server/ratelimit.py).
  const POINTER_GAP_MS = 8;
  let pendingPointer = null, pointerSent = -Infinity;
  function sendPointer() {
    if (pendingPointer) { send(pendingPointer); pendingPointer = null; pointerSent = performance.now(); }
  }
  function pointerTo(e) {
    const p = toWorld(e);
    if (p) pendingPointer = { type: "pointer", x: p[0], y: p[1], t: stamp() };
  }
  window.addEventListener("pointerdown", (e) => {
    if (!onCanvas(e)) return;
    swallow(e);
    state.pointerDown = true;
    pointerTo(e);
    sendPointer();
  }, true);
  window.addEventListener("pointermove", (e) => {
    if (!onCanvas(e) && !state.pointerDown) return;
    if (onCanvas(e)) swallow(e);
    if (state.pointerDown && onCanvas(e)) {
      pointerTo(e);
      if (performance.now() - pointerSent >= POINTER_GAP_MS) sendPointer();
    }
  }, true);
  function pointerUp(e) {
    if (onCanvas(e)) swallow(e);
    if (state.pointerDown) {
      state.pointerDown = false;
      pendingPointer = null;
      send({ type: "pointer", x: null, y: null, t: stamp() });
    }
  }
  window.addEventListener("pointerup", pointerUp, true);
  window.addEventListener("pointercancel", pointerUp, true);
  for (const kind of ["wheel", "contextmenu", "dblclick", "mousedown", "touchstart", "touchmove"]) {
    window.addEventListener(kind, (e) => { if (onCanvas(e)) swallow(e); }, { capture: true, passive: false });
  }

  // ---------------------------------------------------------------- gamepad, and the 60 Hz pump
  // The Gamepad API has no events for the stick: it is read 60 times a second.
  function pollGamepad() {
    const pads = navigator.getGamepads ? navigator.getGamepads() : [];
    const pad = Array.from(pads || []).find((p) => p && p.connected);
    if (!pad || pad.axes.length < 2) return;
    const b = INPUT().stick_bound;
    const sx = Math.max(-b, Math.min(b, pad.axes[0]));
    const sy = Math.max(-b, Math.min(b, -pad.axes[1]));
    const { up, right } = axes();  // the stick moves the herder as the view shows it
    const x = sx * right[0] + sy * up[0], y = sx * right[1] + sy * up[1];
    if (Math.abs(x - state.stick[0]) > GAMEPAD_EPS || Math.abs(y - state.stick[1]) > GAMEPAD_EPS) {
      state.stick = [x, y];
      send({ type: "gamepad", x, y, t: stamp() });
    }
    if (pad.buttons[0] && pad.buttons[0].pressed && !state.padStart) send({ type: "start" });
    state.padStart = Boolean(pad.buttons[0] && pad.buttons[0].pressed);
  }
  setInterval(() => { sendPointer(); pollGamepad(); }, 1000 / 60);

  // ---------------------------------------------------------------- prediction
  // A block with predict on (the view's "predict"): the server leaves this person's herder
  // out of this tab's scene and sends its position each frame ({"type": "frame"}); the page
  // draws it itself (#herding-own, over the canvas) where the input it has sent is taking it:
  // the held input as the server holds it (policies/human.py's InputState, folded from the
  // messages sent), moved in the server's own steps (dt, the per-axis speed limit, the walls,
  // herding/dynamics.py). Each frame is the server's position for input the page held one
  // round trip earlier: the prediction of that moment is pulled towards it (CORRECTION of the
  // difference per frame, the later predictions with it), so an error fades in a few frames
  // and a herder at rest ends exactly where the server has it; a jump (a new trial) is taken
  // at once. Outside a running trial the herder is drawn where the server has it.
  const KEY_AXES = { up: [1, 1], down: [1, -1], left: [0, -1], right: [0, 1] };
  const CORRECTION = 0.3;  // of a frame's difference, applied as it arrives
  const JUMP_M = 0.2;      // a difference larger than this is a jump (taken at once), m
  const HISTORY_MS = 2000;
  const held = { keys: new Set(), pointer: null, stick: [0, 0], device: "keyboard" };
  function fold(m) {  // InputState.apply, for a message as the server will get it
    if (m.type === "key") { if (m.down) held.keys.add(m.key); else held.keys.delete(m.key); held.device = "keyboard"; }
    else if (m.type === "pointer") { held.pointer = m.x === null ? null : [m.x, m.y]; held.device = "pointer"; }
    else if (m.type === "gamepad") { held.stick = [m.x, m.y]; held.device = "gamepad"; }
    else if (m.type === "release") { held.keys.clear(); held.pointer = null; held.stick = [0, 0]; }
  }
  // own: the server's last frame (k, p, at: when it came, ms) and what is drawn (drawn, drawnAt)
  const own = { k: null, server: null, at: null, p: null, step: 0, last: null, history: [],
    drawn: null, drawnAt: null, frames: 0 };
  state.own = own;
  function command(p, P) {  // InputState.command, m/s
    const v = P.max_speed;
    let c = [0, 0];
    if (held.device === "keyboard") held.keys.forEach((k) => { c[KEY_AXES[k][0]] += KEY_AXES[k][1] * v; });
    else if (held.device === "pointer" && held.pointer) c = [0, 1].map((i) => (held.pointer[i] - p[i]) / P.pointer_lag_s);
    else if (held.device === "gamepad") c = held.stick.map((x) => (Math.abs(x) < P.dead_zone ? 0 : x * v));
    return c.map((x) => Math.max(-v, Math.min(v, x)));
  }
  function moved(p, c, s, P) {  // p after s seconds at command c, stopped by the walls, m
    const lim = [state.view.field[0] / 2 - P.radius, state.view.field[1] / 2 - P.radius];
    return [0, 1].map((i) => Math.max(-lim[i], Math.min(lim[i], p[i] + c[i] * s)));
  }
  function median(xs) { const a = [...xs].sort((x, y) => x - y); return a.length ? a[a.length >> 1] : 0; }
  const rtts = [];
  function onFrame(msg) {
    const now = performance.now();
    own.k = msg.k; own.server = msg.own; own.at = now; own.frames += 1;
    const P = state.view && state.view.predict;
    const running = state.status && state.status.state === "running";
    if (!P || !running || !own.p || Math.hypot(msg.own[0] - own.p[0], msg.own[1] - own.p[1]) > JUMP_M) {
      own.p = msg.own.slice(); own.step = 0; own.history = [];
      return;
    }
    // the prediction of the moment whose input this frame shows: one round trip ago
    const then = now - median(rtts);
    let h = own.history.find((e) => e.t >= then) || own.history[own.history.length - 1];
    const was = h ? h.p : own.p;
    const d = [0, 1].map((i) => CORRECTION * (msg.own[i] - was[i]));
    own.p = own.p.map((x, i) => x + d[i]);
    own.history.forEach((e) => { e.p = e.p.map((x, i) => x + d[i]); });
  }
  function project(xy, r) {  // a world point, m, as a point of the page, px (cf. toWorld)
    const v = state.view;
    const px = r.height / (2 * v.height * Math.tan(v.fov / 2));
    const { up, right } = axes();
    const c = v.centre || [0, v.centre_y || 0];
    const d = [xy[0] - c[0], xy[1] - c[1]];
    return [r.left + r.width / 2 + (d[0] * right[0] + d[1] * right[1]) * px,
      r.top + r.height / 2 - (d[0] * up[0] + d[1] * up[1]) * px, px];
  }
  const ownEl = document.createElement("div");
  ownEl.id = "herding-own";
  ownEl.hidden = true;
  ownEl.append(document.createElement("div"));
  function predictFrame(t) {
    requestAnimationFrame(predictFrame);
    const P = state.view && state.view.predict;
    const canvas = document.querySelector("canvas");
    if (!P || !own.p || !canvas || watching) { ownEl.hidden = true; own.last = t; return; }
    if (state.status && state.status.state === "running" && own.last !== null) {
      // the server's steps of dt, then the part of one step since (not kept: drawn only)
      own.step += Math.min(t - own.last, 250) / 1000;
      while (own.step >= P.dt) {
        own.p = moved(own.p, command(own.p, P), P.dt, P);
        own.step -= P.dt;
        own.history.push({ t: performance.now(), p: own.p.slice() });
      }
      while (own.history.length && own.history[0].t < t - HISTORY_MS) own.history.shift();
    }
    own.last = t;
    const at = own.step > 0 ? moved(own.p, command(own.p, P), own.step, P) : own.p;
    const [x, y, px] = project(at, canvas.getBoundingClientRect());
    const ring = 2 * P.radius * P.ring * px;
    Object.assign(ownEl.style, { width: `${ring}px`, height: `${ring}px`,
      transform: `translate(${x - ring / 2}px, ${y - ring / 2}px)`, background: `rgb(${P.rgb.ring})` });
    Object.assign(ownEl.firstChild.style, { width: `${100 / P.ring}%`, height: `${100 / P.ring}%`,
      background: `rgb(${P.rgb.you})` });
    ownEl.hidden = false;
    own.drawn = at; own.drawnAt = t;
  }
  requestAnimationFrame(predictFrame);

  // ---------------------------------------------------------------- heads-up display
  const hud = document.createElement("div");
  hud.id = "herding-hud";
  const panel = document.createElement("div");
  panel.id = "herding-panel";
  const panelText = document.createElement("div");
  const button = document.createElement("button");
  button.id = "herding-start";
  button.addEventListener("click", () => send({ type: "start" }));
  panel.append(panelText, button);
  function mount() {
    document.body.classList.toggle("herding-touch", touch);
    document.body.append(ownEl, hud, panel);
    render();
  }
  if (document.body) mount(); else document.addEventListener("DOMContentLoaded", mount);

  function fmt(x, digits = 1) { return (typeof x === "number") ? x.toFixed(digits) : "–"; }
  function outcomeText(o) {
    if (!o) return "";
    return o.error ? "Something went wrong on the server; this trial could not be saved. Please tell the experimenter." :
      o.success ? `Well done: all targets held in ${fmt(o.completion_time_s)} s.` :
      o.ended === "aborted" ? "This trial was stopped." :
      typeof o.inside === "number" ? `Time is up: ${o.inside} of ${o.targets} targets were inside the ${colour("region") || "marked"} circle at the end, and all of them must be held there.` :
      "Time is up: the targets were not held long enough.";
  }
  // The display: one span per field (data-field), each kept whole, wrapping between them.
  function setHud(parts) {
    hud.replaceChildren();
    parts.forEach(([field, text], i) => {
      if (i) hud.append("  ·  ");
      const span = document.createElement("span");
      span.dataset.field = field;
      span.textContent = text;
      hud.append(span);
    });
  }
  // The colours' words (server/scene.py's COLOURS), once the server has sent them.
  function colour(role) { return (state.view && state.view.colours && state.view.colours[role]) || ""; }
  const key = (name) => (touch ? "" : ` (${name})`);  // a key's name, where there are keys
  function say(text, label) {
    panel.hidden = false;
    panelText.textContent = text;
    button.hidden = !label;
    button.textContent = label || "";
  }
  function render() {
    const s = state.status;
    const conn = state.connected ? "● connected" : "○ connection lost: reconnecting…";
    if (state.ended) {  // replaced by a newer page, or the session expired: nothing to retry
      stopScene();
      setHud([["page", watching ? "Session ended" : "This page is no longer active"]]);
      say(state.ended);
      if (watching) follow();
      return;
    }
    if (state.gone) {
      setHud([["page", "Link not valid"]]);
      say("This game's link is no longer valid: its session has ended. If you are taking part in a study, open the study link you were given again.");
      return;
    }
    if (!state.connected && s && s.state !== "done") {
      setHud([["connection", conn]]);
      say("The connection to the server was lost. Reconnecting automatically… Please keep this tab open.");
      return;
    }
    if (!s) { setHud([["connection", conn]]); say("Connecting…"); return; }
    const parts = [["trial", `Trial ${s.trial} of ${s.of}${s.practice ? " (practice)" : ""}`]];
    if (s.time_left_s !== undefined) {
      parts.push(["time", `Time left ${fmt(s.time_left_s)} s`]);
      parts.push(["inside", `Inside ${s.inside}/${s.targets}`]);
      parts.push(["held", `Held ${fmt(s.hold_s)} / ${fmt(s.hold_goal_s, 0)} s`]);
    }
    parts.push(["connection", conn]);
    setHud(parts);
    let text = "";
    let label = "";
    if (watching) {
      const marked = `ringed ${colour("you")}`;
      const who = s.partner === "human" ? [["who", `${marked}: the two people`]]
        : [["who", `${marked}: the person`], ["agent", `${colour("partner")}: the agent (${s.partner || "–"})`]];
      setHud([["watching", `Watching: ${s.state}`], ...who, ...parts]);
      panel.hidden = true;
      return;
    }
    if (s.replay) {
      setHud([["replay", `Replay of ${s.replay}`], ["frame", `frame ${s.frame + 1} of ${s.frames}`], ...parts.slice(1)]);
      const play = touch ? "The button plays" : "Space plays";
      text = s.state === "feedback" ? `End of the recording. ${play} it again.` :
        `Replay of ${s.replay}. ${play} and pauses.`;
      label = (s.state === "feedback" ? "Play again" : "Play") + key("Space");
    } else if (s.state === "waiting") {
      text = s.code ? `Waiting for your partner. They open ${location.origin}/ and join with code ${s.code}.`
        : (s.waiting_for || []).some((i) => i !== state.seat) ? "Waiting for your partner to open the game…"
        : "Waiting for the connection…";
      if (s.code && s.outcome) text = `Your partner has left. Waiting for them to come back (they rejoin with code ${s.code}).`;
    } else if (s.state === "ready") {
      const other = s.ready && s.ready.length && !s.ready.includes(state.seat) ? " Your partner is ready." : "";
      const mine = s.ready && s.ready.includes(state.seat);
      text = mine ? "Waiting for your partner to start…" : !colour("you") ? "Connecting…" : `Trial ${s.trial} of ${s.of}${s.practice ? " (practice)" : ""}. ` +
        `Your herder is the ${colour("you")} one with the ${colour("ring")} ring. ` +
        (touch ? "Move it by touching the field and keeping your finger on it: your herder follows your finger. "
          : "Move it with W A S D or the arrow keys, by holding the mouse on the field, or with a gamepad. ") +
        `Bring all targets into the ${colour("region")} circle and keep them there.${other}`;
      label = mine ? "" : "Start" + key("Space");
    } else if (s.state === "queued") {
      text = s.notice || "Waiting for a free place on the server…";
    } else if (s.state === "countdown") {
      text = typeof s.countdown_s === "number" ? `Get ready: the trial starts in ${s.countdown_s} s…` : "Get ready…";
    } else if (s.state === "feedback") {
      text = outcomeText(s.outcome);
      label = (s.last ? "Go on" : "Next trial") + key("Space");
    } else if (s.state === "done") {
      text = `${outcomeText(s.outcome)} That was the last trial of this part. Going on…`;
      if (!state.leaving) { state.leaving = true; setTimeout(() => { location.href = back || (state.seat === 0 && s.after) || "/end"; }, 2500); }
    }
    // a trial the notice says was stopped is not said to be stopped a second time
    const told = s.state === "feedback" && s.outcome && s.outcome.ended === "aborted" && !s.outcome.error;
    if (s.notice && ["ready", "waiting", "feedback"].includes(s.state)) text = told ? s.notice : s.notice + " " + text;
    const partnerAway = (s.away || []).some((i) => i !== state.seat);
    if (s.state === "running" && partnerAway) {
      say(`Your partner's connection was lost. The trial goes on; it stops if they are not back within ${fmt(s.grace_s, 0)} s.`);
      return;
    }
    panel.hidden = (s.state === "running");
    panelText.textContent = text;
    button.hidden = !label;
    button.textContent = label;
  }

  // ---------------------------------------------------------------- the socket
  function aspect() {
    const c = document.querySelector("canvas");
    const r = c ? c.getBoundingClientRect() : { width: innerWidth, height: innerHeight };
    return Math.max(0.1, Math.min(19, r.width / Math.max(1, r.height)));
  }
  let lastAspect = 0;
  function reportView() {
    const a = aspect();
    // the layout follows the same shape the server fits the camera to (server/scene.py's fit)
    if (document.body) document.body.classList.toggle("herding-portrait", a < 1);
    if (Math.abs(a - lastAspect) > 0.01 * a) { lastAspect = a; send({ type: "hello", aspect: a }); }
  }
  function connect() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    ws = new WebSocket(watching ? `${scheme}://${location.host}/ws/watch/${sid}?token=${encodeURIComponent(token)}`
      : `${scheme}://${location.host}/ws/play/${sid}?seat=${seat}&key=${encodeURIComponent(params.get("key") || "")}&tab=${tab}`);
    ws.onopen = () => { state.connected = true; state.retries = 0; lastAspect = 0; reportView(); render(); };
    ws.onmessage = (ev) => {
      const msg = JSON.parse(ev.data);
      if (msg.type === "status") { state.status = msg; render(); }
      else if (msg.type === "view") { state.view = msg; render(); }
      else if (msg.type === "input") state.input = msg;
      else if (msg.type === "frame") onFrame(msg);
      else if (msg.type === "pong") {
        if (msg.id) send({ type: "echo", id: msg.id });  // at once: the server times it
        state.lastPong = msg;
        state.pongs += 1;
        state.rtt = stamp() - msg.t;
        rtts.push(state.rtt);
        if (rtts.length > 5) rtts.shift();
      }
      else if (msg.type === "error") { state.errors.push(msg.message); console.warn("herding:", msg.message); }
      else if (msg.type === "ended") { state.ended = msg.message; render(); }
    };
    ws.onclose = (ev) => {
      state.connected = false;
      fold({ type: "release" });  // the server lets go of a seat whose page went away
      if (ev.code === 4409) state.ended = state.ended || "This page was closed by the server.";
      if (back && (ev.code === 4404 || ev.code === 4403 || ev.code === 4410)) {
        location.href = back;  // the session is gone (a restart, or it expired): the study resumes
        return;
      }
      if (ev.code === 4410) state.ended = state.ended || "This page was closed by the server.";
      if (ev.code === 4404 || ev.code === 4403) state.gone = true;
      render();
      if (state.ended || state.gone || (state.status && state.status.state === "done")) return;
      state.retries += 1;
      setTimeout(connect, Math.min(5000, 500 * state.retries));
    };
  }
  addEventListener("resize", reportView);
  setInterval(reportView, 500);  // the canvas appears, and docked panels change its size
  setInterval(() => send({ type: "ping", t: stamp() }), 1000);
  connect();
})();
