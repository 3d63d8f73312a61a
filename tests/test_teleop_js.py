"""The device page's own JavaScript, run under Node: the SpaceMouse decoder on byte fixtures
of both report layouts (built here with ``struct`` from the documented format), and the
keyboard / gamepad mappings of ``web_assets/device.js``.
"""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

ASSETS = Path(__file__).resolve().parents[1] / "web_assets"
NODE = shutil.which("node")
pytestmark = pytest.mark.skipif(NODE is None, reason="node is not installed")

# Feeds each case's reports to a fresh decoder; prints raw axes, buttons and the twist.
_DECODER_HARNESS = """
const sm = require(process.argv[1]);
const cases = JSON.parse(require("fs").readFileSync(0, "utf8"));
const out = cases.map((reports) => {
  const d = new sm.SpaceMouseDecoder();
  for (const [id, hex] of reports) d.update(id, Uint8Array.from(Buffer.from(hex, "hex")));
  return { translation: d.translation, rotation: d.rotation, buttons: d.buttons.slice(0, 4), twist: d.twist() };
});
console.log(JSON.stringify(out));
"""


def _node(script: str, module: str, stdin: str = "") -> object:
    done = subprocess.run(
        [NODE, "-e", script, str(ASSETS / module)], input=stdin, capture_output=True, text=True, timeout=30
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def _decode(cases: list[list[tuple[int, bytes]]]) -> list[dict]:
    payload = json.dumps([[[rid, data.hex()] for rid, data in reports] for reports in cases])
    return _node(_DECODER_HARNESS, "spacemouse.js", payload)  # type: ignore[return-value]


def axes(*values: int) -> bytes:
    return struct.pack(f"<{len(values)}h", *values)


def test_older_units_translation_rotation_and_buttons_in_separate_reports():
    older = [
        (1, axes(100, -350, 175)),  # x right 100, y toward the user -350 (pushed away), z down 175
        (2, axes(-70, 0, 350)),  # rotation
        (3, bytes([0b00])),
    ]
    [r] = _decode([older])
    assert r["translation"] == [100, -350, 175] and r["rotation"] == [-70, 0, 350]
    assert r["buttons"] == [False, False, False, False]
    # world = (-y, -x, -z) / 350: pushed away -> +x, right -> -y, pressed down -> -z
    assert r["twist"]["linear"] == pytest.approx([1.0, -100 / 350, -0.5])
    assert r["twist"]["angular"] == [0, 0, 0]  # button 0 not held: translation only


def test_button_0_held_gives_rotation_only():
    [r] = _decode([[(1, axes(100, -350, 175)), (2, axes(-70, 35, 350)), (3, bytes([0b01]))]])
    assert r["buttons"][0] is True
    assert r["twist"]["linear"] == [0, 0, 0]
    assert r["twist"]["angular"] == pytest.approx([-0.1, 0.2, -1.0])


def test_newer_units_send_all_six_axes_in_report_1():
    [r, saturated] = _decode([
        [(1, axes(-35, 70, -350, 10, 20, -30))],
        [(1, axes(0, -500, 0, 0, 0, 0)), (3, bytes([0b10, 0]))],
    ])
    assert r["translation"] == [-35, 70, -350] and r["rotation"] == [10, 20, -30]
    assert r["twist"]["linear"] == pytest.approx([-0.2, 0.1, 1.0])
    assert saturated["twist"]["linear"] == pytest.approx([1.0, 0.0, 0.0])  # +-500 clips to 1
    assert saturated["buttons"][:2] == [False, True]  # button 1: the gripper


def test_a_later_report_updates_only_its_own_axes():
    [r] = _decode([[(1, axes(1, 2, 3, 4, 5, 6)), (1, axes(7, 8, 9))]])
    assert r["translation"] == [7, 8, 9] and r["rotation"] == [4, 5, 6]


def test_vendor_filters_cover_both_vendors():
    out = _node("const sm = require(process.argv[1]); console.log(JSON.stringify(sm.HID_FILTERS));", "spacemouse.js")
    assert {f["vendorId"] for f in out} == {0x256F, 0x046D}  # type: ignore[union-attr]


_DEVICE_HARNESS = """
const t = require(process.argv[1]);
const pad = (axes, pressed) => ({ axes, buttons: Array.from({ length: 17 }, (_, i) => ({ pressed: pressed.includes(i) })) });
console.log(JSON.stringify({
  wa: t.keyboardTwist(new Set(["KeyW", "KeyA"])),
  downRight: t.keyboardTwist(new Set(["ArrowDown", "ArrowRight", "KeyR"])),
  slowYaw: t.keyboardTwist(new Set(["KeyC", "ShiftLeft"])),
  opposite: t.keyboardTwist(new Set(["KeyW", "KeyS"])),
  stickInDeadzone: t.gamepadTwist(pad([0.08, -0.09, 0, 0], [])),
  stick: t.gamepadTwist(pad([0.55, -1, 0, -0.55], [12, 15])),
  save: t.actionMessage("record", { recording: true }),
  start: t.actionMessage("record", { recording: false }),
  space: t.KEY_ACTIONS.Space,
  hidMissing: t.webHidStatus({}, false),
  sendHz: t.SEND_HZ,
}));
"""


def test_keyboard_and_gamepad_mappings():
    r = _node(_DEVICE_HARNESS, "device.js")
    assert r["wa"]["linear"] == [1, 1, 0]  # W forward (+x), A left (+y)
    assert r["downRight"]["linear"] == [-1, -1, 1]
    assert r["slowYaw"]["angular"] == pytest.approx([0, 0, 0.3])
    assert r["opposite"]["linear"] == [0, 0, 0]
    assert r["stickInDeadzone"]["linear"] == [0, 0, 0]  # deadzone 0.1
    assert r["stick"]["linear"] == pytest.approx([1.0, -0.5, 0.5])  # rescaled past the deadzone
    assert r["stick"]["angular"] == pytest.approx([1, 1, 0])  # d-pad right: roll +, up: pitch +
    assert r["save"] == {"type": "record", "action": "save"} and r["start"]["action"] == "start"
    assert r["space"] == "gripper"
    assert "secure context" in r["hidMissing"]["text"] and r["hidMissing"]["available"] is False
    assert r["sendHz"] >= 30
