"""Built-in scenes, one module each, registered by name.

A scene is a module (or a user's ``.py`` file) that defines

- ``DESCRIPTION``: one line;
- ``DEFAULT_STEPS``: how many steps ``particleviz run`` takes by default (optional, 1000);
- ``DEFAULT_EVERY``: record every k-th step by default (optional, 1);
- ``build(seed=0, dt=None, integrator=None, **parameters) -> particleviz.Simulation``: the scene, ready
  to run, with the scene's own dt and integrator used where the arguments are None. Further keyword
  arguments with defaults are the scene's parameters: ``particleviz run SCENE --set NAME=VALUE`` and
  ``particleviz sweep SCENE --grid NAME=V1,V2`` set them, ``particleviz list --params SCENE`` lists them;
- ``metrics(sim) -> dict[str, float]`` (optional): numbers that describe a finished run (e.g. the cloth's
  lowest height), one column each in a sweep's ``results.csv``.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from types import ModuleType

#: scene name -> module name, in the order `particleviz list` prints them
SCENES = {
    "fountain": "fountain",
    "cloth": "cloth",
    "flow": "flow",
    "rope": "rope",
    "worm": "worm",
    "galaxy": "galaxy",
    "rain": "rain",
}


class SceneError(ValueError):
    """Unknown scene name or a scene file that does not define a scene."""


def load_scene(spec: str) -> ModuleType:
    """The scene module for a built-in name or a path to a user's Python file."""
    if spec in SCENES:
        return importlib.import_module(f"{__name__}.{SCENES[spec]}")
    path = Path(spec)
    if path.suffix == ".py" or path.exists():
        if not path.is_file():
            raise SceneError(f"scene file not found: {spec}")
        name = f"particleviz_user_scene_{path.stem}"
        module_spec = importlib.util.spec_from_file_location(name, path)
        if module_spec is None or module_spec.loader is None:
            raise SceneError(f"cannot load scene file {spec}")
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[name] = module
        module_spec.loader.exec_module(module)
        if not callable(getattr(module, "build", None)):
            raise SceneError(f"{spec} does not define build(seed=0, dt=None, integrator=None)")
        return module
    raise SceneError(f"unknown scene {spec!r}; choose one of {', '.join(SCENES)} or give a .py file")


def scene_name(spec: str) -> str:
    """The short name used for default output files."""
    return spec if spec in SCENES else Path(spec).stem


def describe() -> list[tuple[str, str]]:
    """(name, one-line description) for every built-in scene."""
    return [(name, load_scene(name).DESCRIPTION) for name in SCENES]
