"""The Panda the studio draws: light enough for software WebGL, the same shape and colours."""

from __future__ import annotations

import numpy as np

from studio.web.scene import VIEW_TRIANGLES, panda_urdf


def test_the_drawn_panda_is_decimated_but_keeps_its_shape_and_colours() -> None:
    original, drawn = panda_urdf(None).scene.geometry, panda_urdf().scene.geometry
    assert set(drawn) == set(original), "a link mesh went missing"
    assert sum(len(m.faces) for m in original.values()) > 100_000
    assert sum(len(m.faces) for m in drawn.values()) < 25_000  # ~1 frame/s against ~30 in headless Chromium
    for name, mesh in drawn.items():
        assert len(mesh.faces) <= min(VIEW_TRIANGLES, len(original[name].faces))
        assert not hasattr(mesh.visual, "uv"), f"{name} still has a texture: software WebGL draws those slowly"
        # the same place and size: bounding boxes within 3 mm
        assert np.abs(mesh.bounds - original[name].bounds).max() < 3e-3, name
    shade = {name: float(np.asarray(m.visual.vertex_colors)[:, :3].mean()) / 255 for name, m in drawn.items()}
    # linear vertex colours: white links (0.9) and the dark joint rings, drawn before at about 0.06
    # (texture grey 0.22 times the material's 0.25); the texture alone, or a single grey, fails this
    assert max(shade.values()) > 0.75 and min(shade.values()) < 0.1, shade


def test_every_environment_map_the_studio_offers_is_one_viser_draws() -> None:
    """`--environment-map` (default none: software WebGL draws about 4x the frames without one)
    offers viser's own names, so a choice never fails inside viser at start."""
    import typing

    import viser

    from studio.cli.studio import ENVIRONMENT_MAPS, _environment_map

    hint = typing.get_type_hints(viser.SceneApi.configure_environment_map)["hdri"]
    names = {a for arg in typing.get_args(hint) for a in (typing.get_args(arg) or (arg,)) if isinstance(a, str)}
    assert set(ENVIRONMENT_MAPS) - {"none"} == names
    assert _environment_map("none") is None and _environment_map("studio") == "studio"
