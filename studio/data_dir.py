"""Where the studio keeps what it writes: demonstrations, recordings, training runs.

Never the folder the command was started in (a studio started inside the checkout would write
into it). In order: ``--data DIR`` on the command line, the ``LAN_O3DP_DATA`` environment
variable, ``$XDG_DATA_HOME/lan-o3dp``, ``~/.local/share/lan-o3dp``.

    <data>/demos/<task>.zarr      collected demonstrations (teleop and the panel's recorder)
    <data>/recordings/            .viser and HTML recordings of the scene
    <data>/train/<task>-<time>/   runs the panel's "Train on collected demos" starts
"""

from __future__ import annotations

import os
from pathlib import Path

ENV = "LAN_O3DP_DATA"


def data_dir(explicit: str | Path | None = None) -> Path:
    """The data folder (not created here): ``explicit``, else ``$LAN_O3DP_DATA``, else the XDG one."""
    if explicit is not None and str(explicit) != "":
        return Path(explicit).expanduser().resolve()
    if os.environ.get(ENV):
        return Path(os.environ[ENV]).expanduser().resolve()
    xdg = os.environ.get("XDG_DATA_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".local" / "share"
    return (base / "lan-o3dp").resolve()
