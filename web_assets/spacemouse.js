/*
 * 3Dconnexion SpaceMouse decoder for WebHID input reports (no dependencies).
 *
 * Report layouts (docs/design.md, "machine facts"; the report id is not part of `data`):
 *   report 1, 6 bytes  : translation x, y, z as little-endian int16 (older units, e.g.
 *                        SpaceNavigator 0x046D:0xC626; rotation comes in report 2)
 *   report 1, 12 bytes : translation x, y, z then rotation rx, ry, rz (newer and wireless
 *                        units, vendor 0x256F)
 *   report 2, 6 bytes  : rotation rx, ry, rz as little-endian int16
 *   report 3           : buttons, a little-endian bit mask (bit i = button i)
 * Raw axes: x to the right, y toward the user, z down (a right-handed frame); values reach
 * about +-350..+-500. The world frame of the studio (operator behind the robot base looking
 * along +x): forward = +x, left = +y, up = +z, so world = M * raw with
 * M = [[0,-1,0],[-1,0,0],[0,0,-1]] (a proper rotation, so rotations map the same way).
 * Modes as diffusion_policy: button 0 held = rotation only, otherwise translation only;
 * button 1 is the gripper (the page toggles on its press).
 *
 * Loads as a browser script (window.SpaceMouse) or a CommonJS module (tests under Node).
 */
(function (root) {
  "use strict";

  const VENDOR_IDS = [0x256f, 0x046d];
  // WebHID filters: every 3Dconnexion device; Logitech-era units only as multi-axis controllers.
  const HID_FILTERS = [
    { vendorId: 0x256f },
    { vendorId: 0x046d, usagePage: 0x01, usage: 0x08 },
  ];
  const DEFAULT_SCALE = 350; // raw counts at full scale (1/350; units reaching 500 saturate)

  function int16Triple(view, offset) {
    return [view.getInt16(offset, true), view.getInt16(offset + 2, true), view.getInt16(offset + 4, true)];
  }

  function asView(data) {
    if (data instanceof DataView) return data;
    if (data instanceof ArrayBuffer) return new DataView(data);
    if (ArrayBuffer.isView(data)) return new DataView(data.buffer, data.byteOffset, data.byteLength);
    return new DataView(Uint8Array.from(data).buffer); // a plain array of bytes
  }

  /** Decode one input report: {translation?, rotation?, buttons?} with raw int16 axes. */
  function decodeReport(reportId, data) {
    const view = asView(data);
    const out = {};
    if (reportId === 1) {
      if (view.byteLength >= 6) out.translation = int16Triple(view, 0);
      if (view.byteLength >= 12) out.rotation = int16Triple(view, 6);
    } else if (reportId === 2) {
      if (view.byteLength >= 6) out.rotation = int16Triple(view, 0);
    } else if (reportId === 3) {
      const buttons = [];
      for (let i = 0; i < view.byteLength; i++) {
        const byte = view.getUint8(i);
        for (let b = 0; b < 8; b++) buttons.push(((byte >> b) & 1) === 1);
      }
      out.buttons = buttons;
    }
    return out;
  }

  function clip(v) {
    return Math.max(-1, Math.min(1, v));
  }

  /** Raw device axes -> world-frame axes (see M above). */
  function rawToWorld(v) {
    return [-v[1], -v[0], -v[2]];
  }

  /** A decoder that keeps the latest axes and buttons across reports. */
  class SpaceMouseDecoder {
    constructor(options) {
      const opts = options || {};
      this.scale = opts.scale || DEFAULT_SCALE;
      this.translation = [0, 0, 0];
      this.rotation = [0, 0, 0];
      this.buttons = [];
      this.reports = 0;
    }

    /** Feed one report (a WebHID `inputreport` event's reportId and data). */
    update(reportId, data) {
      const r = decodeReport(reportId, data);
      if (r.translation) this.translation = r.translation;
      if (r.rotation) this.rotation = r.rotation;
      if (r.buttons) this.buttons = r.buttons;
      this.reports += 1;
      return r;
    }

    button(i) {
      return Boolean(this.buttons[i]);
    }

    /** The normalised world-frame twist {linear, angular}, each component in [-1, 1]. */
    twist() {
      const s = this.scale;
      const linear = rawToWorld(this.translation).map((v) => clip(v / s));
      const angular = rawToWorld(this.rotation).map((v) => clip(v / s));
      if (this.button(0)) return { linear: [0, 0, 0], angular: angular }; // rotation only
      return { linear: linear, angular: [0, 0, 0] };
    }
  }

  const api = { VENDOR_IDS, HID_FILTERS, DEFAULT_SCALE, decodeReport, rawToWorld, SpaceMouseDecoder };
  root.SpaceMouse = api;
  if (typeof module === "object" && module.exports) module.exports = api;
})(typeof globalThis !== "undefined" ? globalThis : this);
