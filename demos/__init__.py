"""Demonstration data: the crash-safe episode store, recording, scripted collection, replay.

``demos.store`` holds the zarr store (diffusion_policy / DP3 layout, docs/store.md);
``demos.recording`` turns observations into the store's rows and records (teleop and
scripted alike); ``demos.collect`` runs a task's scripted expert into a store;
``demos.replay`` plays stored actions back in the simulator. Only ``sim`` is imported,
and only inside collection and replay.
"""

from demos.collect import CollectReport, collect
from demos.recording import EpisodeRecorder, episode_record
from demos.replay import ReplayReport, replay
from demos.store import DemoStore, Episode, StoreError, StoreLockedError, read_episodes

__all__ = [
    "CollectReport",
    "DemoStore",
    "Episode",
    "EpisodeRecorder",
    "ReplayReport",
    "StoreError",
    "StoreLockedError",
    "collect",
    "episode_record",
    "read_episodes",
    "replay",
]
