"""The guidance panel, driven by one table of the schema's fields (policy.GuidanceParams).

:data:`FIELDS` names, for every field of the schema, how the panel shows it: a dropdown of the
schema's choices, a slider, a checkbox, or a number box where 0 stands for None. :func:`build`
creates the controls, :func:`read` turns them back into a validated GuidanceParams, and
:func:`show` puts the values in use on screen (a task switch, the HTTP API, another control).

Slider ranges hold the value in use: a checkpoint may calibrate rho at 0.3 m past the slider's
usual 0.2, and viser refuses an initial value outside the range (the rest of the panel would not
be built); a value typed past a slider's end widens it instead of being clamped at the next edit.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from policy import GUIDANCE_MODES, GuidanceParams
from policy.config import C_OB_KINDS, COST_KINDS, GRAD_KINDS, SCHEDULERS


@dataclass(frozen=True)
class Field:
    """How one schema field is shown.

    Attributes:
        name: the GuidanceParams field.
        label: the control's label.
        kind: ``dropdown``, ``slider``, ``checkbox`` or ``number`` (0 shows None).
        choices: a dropdown's options (the schema's).
        low, high, step: a slider's usual range and step (``high`` widens to hold the value in use);
            a number box's minimum and step.
        integer: the value is an integer.
        hint: the hover text.
    """

    name: str
    label: str
    kind: str
    choices: tuple[str, ...] = ()
    low: float = 0.0
    high: float = 1.0
    step: float = 1.0
    integer: bool = False
    hint: str | None = None


FIELDS: tuple[Field, ...] = (
    Field("mode", "mode", "dropdown", GUIDANCE_MODES,
          hint="none; noisy: cost on A_k (MPD); clean: on A_0|k (the paper); project: the plan moved out of a margin (beyond the paper)"),
    Field("rho", "rho (m)", "slider", low=0.0, high=0.5, step=0.001, hint="guidance scale, metres per step (noisy, clean)"),
    Field("q_star", "Q* (m)", "slider", low=0.0, high=0.3, step=0.005, hint="safety distance of the paper's cost"),
    Field("steps", "steps", "slider", low=1, high=100, step=1, integer=True, hint="denoising steps (DDIM at most 100)"),
    Field("scheduler", "scheduler", "dropdown", SCHEDULERS),
    Field("grad", "gradient", "dropdown", GRAD_KINDS, hint="exact: through the network; cheap: its Jacobian skipped"),
    Field("xy_only", "xy only", "checkbox", hint="distances in the table plane (the paper's real-robot runs)"),
    Field("clip", "clip (0 = none)", "number", low=0.0, step=0.01, hint="per-waypoint gradient norm clip"),
    Field("window", "window (0 = all)", "number", low=0, step=1, integer=True, hint="guide only the last S steps"),
    Field("last_step", "guide last step", "checkbox"),
    Field("cost", "cost from", "dropdown", COST_KINDS,
          hint="ee: the gripper's waypoints (paper); carried: also the held object's points"),
    Field("c_ob", "C_ob", "dropdown", C_OB_KINDS,
          hint="once: one obstacle point per inference (paper); per_waypoint: each waypoint's nearest obstacle point"),
    Field("margin", "margin (m)", "slider", low=0.005, high=0.15, step=0.005,
          hint="project: clearance every moving part keeps from the obstacle"),
    Field("smooth", "smoothness", "slider", low=0.0, high=100.0, step=1.0,
          hint="project: beta of the correction's metric (0: waypoint by waypoint)"),
    Field("hysteresis", "keep detour side", "checkbox", hint="project: the side chosen first holds between inferences"),
    Field("arm", "arm links too", "checkbox", hint="project: keep the arm's links clear, not only the gripper and held object"),
    Field("execute", "execute (0 = policy's)", "number", low=0, step=1, integer=True,
          hint="project: steps executed while a correction is active"),
    Field("fill", "fill behind obstacles", "checkbox",
          hint="project: measure obstacles with the volume behind their visible points"),
)
assert {f.name for f in FIELDS} == {f.name for f in dataclasses.fields(GuidanceParams)}, "a schema field has no control"


def _shown(field: Field, value: Any) -> Any:
    """The control's value for a schema value (None as 0 in a number box)."""
    if field.kind == "number":
        return (int(value) if field.integer else float(value)) if value is not None else 0
    if field.kind == "slider":
        return int(value) if field.integer else float(value)
    return value


def build(gui: Any, params: GuidanceParams) -> dict[str, Any]:
    """The controls of every field, showing ``params``; returns name -> viser handle."""
    handles = {}
    for f in FIELDS:
        value = _shown(f, getattr(params, f.name))
        if f.kind == "dropdown":
            handles[f.name] = gui.add_dropdown(f.label, f.choices, initial_value=value, hint=f.hint)
        elif f.kind == "checkbox":
            handles[f.name] = gui.add_checkbox(f.label, bool(value), hint=f.hint)
        elif f.kind == "slider":
            low, high = min(f.low, value), max(f.high, value)
            handles[f.name] = gui.add_slider(f.label, low, high, f.step, value, hint=f.hint)
        else:
            handles[f.name] = gui.add_number(f.label, value, min=f.low, step=f.step, hint=f.hint)
    return handles


def read(handles: dict[str, Any], current: GuidanceParams) -> GuidanceParams:
    """The GuidanceParams the controls show, validated by the schema.

    Raises:
        ValueError: a control holds something that is not a number, or the schema refuses the
            values; the message names the control. The caller puts ``current`` back on screen.
    """
    values = {}
    for f in FIELDS:
        raw = handles[f.name].value
        if f.kind in ("slider", "number"):
            if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(float(raw)):
                raise ValueError(f"{f.label} must be a number, got {raw!r}; it shows {_shown(f, getattr(current, f.name))} again")
            if f.kind == "slider" and raw > handles[f.name].max:
                handles[f.name].max = raw  # typed past the end: widen, never clamp it later
            raw = int(round(raw)) if f.integer else float(raw)
            if f.kind == "number" and raw == 0:
                raw = None
        values[f.name] = raw
    return GuidanceParams(**values)


def show(handles: dict[str, Any], params: GuidanceParams) -> None:
    """Put ``params`` on screen (a server-side set: its update event has no client, so the
    panel's own callback ignores it)."""
    for f in FIELDS:
        handle = handles.get(f.name)
        if handle is None:
            continue
        value = _shown(f, getattr(params, f.name))
        if f.kind == "slider":
            if value > handle.max:
                handle.max = value
            if value < handle.min:
                handle.min = value
        if handle.value != value:
            handle.value = value
