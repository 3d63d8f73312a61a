/*
 * The teleoperation device page: keyboard, Gamepad API and WebHID SpaceMouse -> one
 * normalised twist streamed over /ws/teleop at 50 Hz (the server wants >= 30 Hz and stops the
 * arm 70 ms after the stream stops). Messages follow studio/teleop/messages.py, documented
 * in docs/teleop.md. Buttons become gripper / record / reset messages on their press.
 *
 * World frame (docs/design.md): x forward across the table, y to the robot's left, z up.
 * Loads as a browser script (window.LanTeleop; device.html starts it) or under Node (tests).
 */
(function (root) {
  "use strict";

  const SEND_HZ = 50; // margin over the 30 Hz floor: busy machines stretch timers
  const GAMEPAD_DEADZONE = 0.1; // LeRobot's
  const SLOW_FACTOR = 0.3; // Shift held: fine motion

  // Keyboard: event.code -> [linear|angular, axis, sign]. In the spirit of robosuite / LeRobot.
  const KEY_MAP = {
    KeyW: ["linear", 0, +1], ArrowUp: ["linear", 0, +1],
    KeyS: ["linear", 0, -1], ArrowDown: ["linear", 0, -1],
    KeyA: ["linear", 1, +1], ArrowLeft: ["linear", 1, +1],
    KeyD: ["linear", 1, -1], ArrowRight: ["linear", 1, -1],
    KeyR: ["linear", 2, +1], PageUp: ["linear", 2, +1],
    KeyF: ["linear", 2, -1], PageDown: ["linear", 2, -1],
    KeyZ: ["angular", 0, +1], KeyX: ["angular", 0, -1], // roll, about x
    KeyT: ["angular", 1, +1], KeyG: ["angular", 1, -1], // pitch, about y
    KeyC: ["angular", 2, +1], KeyV: ["angular", 2, -1], // yaw, about z
  };
  // Keys that send one message on press.
  const KEY_ACTIONS = {
    Space: "gripper", // toggle
    Enter: "record", // start, or save when recording
    Backspace: "discard",
    KeyN: "reset", // a new scene (next seed)
  };
  // Gamepad (standard mapping): buttons that send one message on press.
  const GAMEPAD_ACTIONS = { 0: "gripper", 9: "record", 8: "discard" }; // A, Start, Back

  function clip(v) {
    return Math.max(-1, Math.min(1, v));
  }

  function zeroTwist() {
    return { linear: [0, 0, 0], angular: [0, 0, 0] };
  }

  /** The twist of the held keys (a Set of event.code); Shift scales it down. */
  function keyboardTwist(held) {
    const t = zeroTwist();
    held.forEach((code) => {
      const m = KEY_MAP[code];
      if (m) t[m[0]][m[1]] += m[2];
    });
    const k = held.has("ShiftLeft") || held.has("ShiftRight") ? SLOW_FACTOR : 1;
    t.linear = t.linear.map((v) => clip(v) * k);
    t.angular = t.angular.map((v) => clip(v) * k);
    return t;
  }

  /** Zero inside the deadzone, rescale the rest so full deflection stays 1. */
  function deadzone(v, dz) {
    const m = Math.abs(v);
    return m < dz ? 0 : (Math.sign(v) * (m - dz)) / (1 - dz);
  }

  /**
   * A standard-mapping gamepad -> twist. Left stick: x (up = forward) and y (left = +y);
   * right stick: z (up) and yaw (left = +); d-pad up/down: pitch; d-pad left/right: roll.
   */
  function gamepadTwist(pad, dz) {
    const d = dz === undefined ? GAMEPAD_DEADZONE : dz;
    const ax = (i) => (pad.axes && pad.axes.length > i ? deadzone(pad.axes[i], d) : 0);
    const btn = (i) => (pad.buttons && pad.buttons[i] && pad.buttons[i].pressed ? 1 : 0);
    return {
      linear: [clip(-ax(1)), clip(-ax(0)), clip(-ax(3))],
      angular: [btn(15) - btn(14), btn(12) - btn(13), clip(-ax(2))],
    };
  }

  function addTwists(a, b) {
    return {
      linear: a.linear.map((v, i) => clip(v + b.linear[i])),
      angular: a.angular.map((v, i) => clip(v + b.angular[i])),
    };
  }

  /** The message an action key or button sends, given the last server state. */
  function actionMessage(action, state) {
    if (action === "gripper") return { type: "gripper", command: "toggle" };
    if (action === "record") return { type: "record", action: state && state.recording ? "save" : "start" };
    if (action === "discard") return { type: "record", action: "discard" };
    if (action === "reset") return { type: "reset" };
    return null;
  }

  function webHidStatus(nav, secure) {
    if (nav && nav.hid) return { available: true, text: "WebHID available: click Connect SpaceMouse" };
    if (!secure) return { available: false, text: "WebHID unavailable: this page is not a secure context (use localhost or HTTPS)" };
    return { available: false, text: "WebHID unavailable in this browser (use Chromium or Chrome)" };
  }

  // The page ---------------------------------------------------------------------------------

  function startDevicePage(doc, win) {
    const $ = (id) => doc.getElementById(id);
    const params = new URLSearchParams(win.location.search);
    const wsPath = (doc.body.dataset.wsPath || "/ws/teleop");
    let token = params.get("token") || win.sessionStorage.getItem("lan-o3dp-token") || "";
    if (params.get("token")) {
      // Keep the token out of the address bar, history and screenshots; the tab remembers it.
      win.sessionStorage.setItem("lan-o3dp-token", token);
      params.delete("token");
      const rest = params.toString();
      win.history.replaceState(null, "", win.location.pathname + (rest ? "?" + rest : "") + win.location.hash);
    }
    const held = new Set();
    const prevPad = {};
    let socket = null;
    let lastState = null;
    let sent = 0;
    let received = 0;
    let mouse = null; // SpaceMouseDecoder once a device is granted
    let mousePrev1 = false;

    const hid = webHidStatus(win.navigator, win.isSecureContext);
    $("webhid").textContent = hid.text;
    $("webhid").dataset.available = String(hid.available);
    $("connect-spacemouse").disabled = !hid.available;
    $("token").value = token;

    function send(msg) {
      if (socket && socket.readyState === 1) {
        socket.send(JSON.stringify(msg));
        return true;
      }
      return false;
    }

    function act(action) {
      const msg = actionMessage(action, lastState);
      if (msg) send(msg);
    }

    function showState(s) {
      lastState = s;
      $("task").textContent = s.task + " (seed " + s.seed + "): " + s.instruction;
      $("episodes").textContent = s.episodes + " / " + s.target_episodes;
      $("recording").textContent = s.recording ? "recording, " + s.steps + " steps" : "not recording";
      $("recording").dataset.recording = String(s.recording);
      $("success").textContent = s.success ? "success" : "not yet";
      $("success").dataset.success = String(s.success);
      $("ee").textContent = s.ee_position.map((v) => v.toFixed(3)).join(", ");
      $("ee").dataset.x = String(s.ee_position[0]);
      $("gripper").textContent = (s.gripper_closed ? "closed" : "open") + " (" + (1000 * s.gripper).toFixed(0) + " mm)";
      $("problem").textContent = s.problem || "";
    }

    function connect() {
      const scheme = win.location.protocol === "https:" ? "wss:" : "ws:";
      const url = scheme + "//" + win.location.host + wsPath + "?token=" + encodeURIComponent(token);
      socket = new win.WebSocket(url);
      $("connection").textContent = "connecting";
      socket.onopen = () => ($("connection").textContent = "connected");
      socket.onclose = () => {
        $("connection").textContent = "disconnected (check the token); retrying";
        win.setTimeout(connect, 1000);
      };
      socket.onmessage = (ev) => {
        const msg = JSON.parse(ev.data);
        if (msg.type === "state") {
          received += 1;
          showState(msg);
        } else if (msg.type === "error") {
          $("last-error").textContent = msg.error;
        } else if (msg.type === "record") {
          $("last-record").textContent = msg.status + (msg.episode !== null ? " as episode " + msg.episode : "") +
            " (" + msg.length + " steps)";
        }
      };
    }

    $("token-form").addEventListener("submit", (ev) => {
      ev.preventDefault();
      token = $("token").value.trim();
      win.sessionStorage.setItem("lan-o3dp-token", token);
      if (socket) socket.close();
    });

    const typing = (ev) => ev.target && /^(INPUT|TEXTAREA|SELECT)$/.test(ev.target.tagName);
    win.addEventListener("keydown", (ev) => {
      if (typing(ev)) return;
      if (KEY_MAP[ev.code] || KEY_ACTIONS[ev.code]) ev.preventDefault();
      if (ev.repeat) return;
      if (KEY_ACTIONS[ev.code]) act(KEY_ACTIONS[ev.code]);
      held.add(ev.code);
    });
    win.addEventListener("keyup", (ev) => held.delete(ev.code));
    win.addEventListener("blur", () => held.clear()); // a lost key-up must not keep the arm going

    $("connect-spacemouse").addEventListener("click", async () => {
      try {
        const devices = await win.navigator.hid.requestDevice({ filters: root.SpaceMouse.HID_FILTERS });
        if (!devices.length) return;
        const dev = devices[0];
        if (!dev.opened) await dev.open();
        mouse = new root.SpaceMouse.SpaceMouseDecoder();
        dev.addEventListener("inputreport", (e) => mouse.update(e.reportId, e.data));
        $("spacemouse").textContent = "SpaceMouse: " + (dev.productName || "connected");
      } catch (err) {
        $("spacemouse").textContent = "SpaceMouse: " + err;
      }
    });
    doc.querySelectorAll("[data-send]").forEach((b) =>
      b.addEventListener("click", () => act(b.dataset.send))
    );

    function tick() {
      let twist = keyboardTwist(held);
      const pads = win.navigator.getGamepads ? win.navigator.getGamepads() : [];
      let padNames = [];
      for (const pad of pads) {
        if (!pad) continue;
        padNames.push(pad.id);
        twist = addTwists(twist, gamepadTwist(pad));
        for (const [i, action] of Object.entries(GAMEPAD_ACTIONS)) {
          const key = pad.index + ":" + i;
          const now = Boolean(pad.buttons[i] && pad.buttons[i].pressed);
          if (now && !prevPad[key]) act(action);
          prevPad[key] = now;
        }
      }
      $("gamepad").textContent = padNames.length ? "Gamepad: " + padNames.join(", ") : "Gamepad: none (press a button to wake it)";
      if (mouse) {
        twist = addTwists(twist, mouse.twist());
        const b1 = mouse.button(1);
        if (b1 && !mousePrev1) act("gripper");
        mousePrev1 = b1;
      }
      if (send({ type: "twist", linear: twist.linear, angular: twist.angular })) sent += 1;
    }
    win.setInterval(tick, 1000 / SEND_HZ);
    let lastSent = 0, lastReceived = 0;
    win.setInterval(() => {
      $("rates").textContent = "sending " + (sent - lastSent) + " Hz, state " + (received - lastReceived) + " Hz";
      lastSent = sent;
      lastReceived = received;
    }, 1000);
    connect();
    return { send, state: () => lastState };
  }

  const api = {
    SEND_HZ, GAMEPAD_DEADZONE, KEY_MAP, KEY_ACTIONS, GAMEPAD_ACTIONS,
    keyboardTwist, gamepadTwist, deadzone, addTwists, actionMessage, webHidStatus, startDevicePage,
  };
  root.LanTeleop = api;
  if (typeof module === "object" && module.exports) module.exports = api;
})(typeof globalThis !== "undefined" ? globalThis : this);
