"""A viewer without a browser: a websocket client that speaks viser's protocol version and reads
(and counts) every message the studio's viser server sends it, as a page would."""

from __future__ import annotations

import contextlib
import threading
from typing import Iterator


class Viewer:
    def __init__(self) -> None:
        self.messages = 0  # websocket messages received (viser batches several scene messages in one)


@contextlib.contextmanager
def viewer(port: int) -> Iterator[Viewer]:
    """Connect to the viser server on ``port`` for the ``with`` block."""
    import viser
    from websockets.sync.client import connect

    import msgspec
    from viser._messages import ViewerCameraMessage

    ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[f"viser-v{viser.__version__}"], max_size=None)
    # viser counts a client as connected from its first camera message, as a page sends at start
    camera = ViewerCameraMessage(wxyz=(1.0, 0.0, 0.0, 0.0), position=(2.8, 0.75, 1.5), fov=1.0, near=0.01, far=100.0,
                                 image_height=700, image_width=1100, look_at=(0.3, 0.75, 0.05),
                                 up_direction=(0.0, 0.0, 1.0))
    ws.send(msgspec.msgpack.encode(camera.as_serializable_dict()))
    v = Viewer()

    def read() -> None:
        with contextlib.suppress(Exception):  # the connection closes at the end of the block
            while True:
                ws.recv()
                v.messages += 1

    reader = threading.Thread(target=read, name="test-viewer", daemon=True)
    reader.start()
    try:
        yield v
    finally:
        ws.close()
        reader.join(timeout=5)
