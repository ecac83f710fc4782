"""Sinks: where frames go. Each sink's third-party library is imported only when that sink is used.

``RerunSink(path)`` (.rrd), ``McapSink(path)`` (MCAP for Foxglove), ``ViserSink(host, port)`` (live web view).
"""

from __future__ import annotations

import importlib

from .base import ColliderInfo, Frame, SceneInfo, Sink

_LAZY = {
    "RerunSink": ".rerun_sink",
    "McapSink": ".mcap_sink",
    "ViserSink": ".viser_sink",
    "load_recording": ".readers",
    "frame_points_f32": "._files",
}

__all__ = ["ColliderInfo", "Frame", "SceneInfo", "Sink", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        module = importlib.import_module(_LAZY[name], __name__)
        return getattr(module, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
