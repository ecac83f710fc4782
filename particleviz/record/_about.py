"""The "about" text both viewers show beside a scene: its name, what it shows, the integrator, dt and
the frame interval, and what its colours mean (:attr:`SceneInfo.legend`). One text for Rerun's text
view and viser's panel, so they never disagree."""

from __future__ import annotations

import numpy as np

from ._viser_scene import PINNED_COLOR
from .base import SceneInfo

__all__ = ["about_markdown", "legend_class_ids", "legend_entries", "seconds"]

#: the legend's entry for pinned particles, which every viewer draws in PINNED_COLOR
PINNED_LABEL = "pinned (fixed in place)"


def legend_entries(scene: SceneInfo) -> list[tuple[str, tuple[int, int, int]]]:
    """The scene's legend, and the pinned particles' colour when some are pinned."""
    entries = list(scene.legend)
    if scene.fixed is not None and np.any(scene.fixed):
        entries.append((PINNED_LABEL, PINNED_COLOR))
    return entries


def seconds(t: float) -> str:
    """``t`` [s] in the unit a reader expects: ``2 ms``, ``0.5 µs``, ``1.5 s``."""
    t = float(t)
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("µs", 1e-6)):
        if abs(t) >= scale or unit == "µs":
            return f"{t / scale:.4g} {unit}"
    return f"{t:g} s"


def about_markdown(scene: SceneInfo, legend: bool = True) -> str:
    """Markdown: the scene's name and description, ``integrator · dt · a frame every k steps (t)``, and
    with ``legend`` a list item per legend entry (its colour as ``rgb(r, g, b)``; viser's panel draws
    swatches instead)."""
    integrator = scene.extra.get("integrator", "")
    lines = [f"**{scene.name}**" + (f": {scene.description}" if scene.description else "")]
    steps = "a frame every step" if scene.every == 1 else f"a frame every {scene.every} steps"
    run = [f"integrator `{integrator}`" if integrator else "", f"dt = {seconds(scene.dt)}",
           f"{steps} ({seconds(scene.dt * scene.every)})"]
    lines.append(" · ".join(part for part in run if part))
    entries = legend_entries(scene) if legend else []
    if entries:
        lines.append("colours:\n" + "\n".join(f"- {label}: rgb{tuple(rgb)}" for label, rgb in entries))
    return "\n\n".join(lines)


def legend_class_ids(scene: SceneInfo, colors: np.ndarray) -> np.ndarray | None:
    """``(N,)`` uint16 class ids for particles of ``(N, 3)`` ``colors``: the index of the
    :func:`legend_entries` entry whose colour a particle has, one past the last for a particle of none
    (None without a legend)."""
    entries = legend_entries(scene)
    if not entries:
        return None
    colors = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
    ids = np.full(len(colors), len(entries), dtype=np.uint16)
    for i, (_label, rgb) in enumerate(entries):
        ids[np.all(colors == np.asarray(rgb, dtype=np.uint8), axis=1)] = i
    return ids
