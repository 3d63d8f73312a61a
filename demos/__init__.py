"""Demonstration data: the crash-safe episode store, scripted collection and replay.

``demos.store`` holds the zarr store (diffusion_policy / DP3 layout); ``demos.collect``
runs a task's scripted expert into it; ``demos.replay`` plays stored actions back in the
simulator. Only ``sim`` is imported, and only by collection and replay.
"""

from demos.store import DemoStore, Episode, StoreError, StoreLockedError

__all__ = ["DemoStore", "Episode", "StoreError", "StoreLockedError"]
