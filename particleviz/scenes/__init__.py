"""Built-in scenes, one module each, found by their file: a scene is one file.

A scene is a module of this package (or a user's ``.py`` file) that defines

- ``DESCRIPTION``: one line;
- ``build(seed=0, dt=None, integrator=None, **params) -> particleviz.Simulation``: the scene, ready to run,
  with the scene's own dt and integrator used where the arguments are None; further keyword arguments
  with defaults are its parameters (``particleviz run SCENE --set NAME=VALUE``), their types the
  annotations (``int``, ``float``, ``bool``, ``str``);
- optionally ``DEFAULT_STEPS`` (how many steps ``particleviz run`` takes, 1000), ``DEFAULT_EVERY``
  (record every k-th step, 1), ``ENERGY`` (``"passive"``, ``"conservative"`` or ``"driven"``, for the
  energy audit; a scene that declares none is ``"driven"`` and not audited), ``ENERGY_QUICK``
  (``build()`` options for the quick audit, e.g. fewer particles; default none), ``REVIEW`` (how
  ``particleviz record-review`` records it: a dict with ``steps``, ``every``, ``options`` for
  ``build()`` and a ``note``; default the scene's own steps and every), ``metrics(sim) -> dict``
  (numbers a sweep reports), ``LIMITS`` (each parameter's interval, ``"[1, 10000]"``, or its allowed
  values) and ``REQUIRES`` (conditions on several parameters): :mod:`particleviz.params` checks every
  value against them before ``build()`` runs, with one line naming the parameter.

Dropping ``NAME.py`` with a ``DESCRIPTION`` and a ``build`` into this folder makes ``NAME`` a built-in
scene everywhere: ``particleviz list``, ``run``, ``sweep``, ``record-review``, ``screenshots``, ``bench
energy``'s audit, the demo launcher (``demos/launch.py NAME``) and the tests that run every scene (they
read what they expect of a scene from these attributes, not from a table of names). Modules whose name
starts with ``_`` are not scenes.
"""

from __future__ import annotations

import importlib
import importlib.util
import pkgutil
import sys
from pathlib import Path
from types import ModuleType


def _discover() -> dict[str, str]:
    """scene name -> module name for every scene module in this package, alphabetically."""
    found = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_") or info.ispkg:
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        if isinstance(getattr(module, "DESCRIPTION", None), str) and callable(getattr(module, "build", None)):
            found[info.name] = info.name
    return found


#: scene name -> module name, in the order `particleviz list` prints them
SCENES = _discover()


#: the module-name prefix of a user's scene file loaded by :func:`load_scene`
USER_SCENE_PREFIX = "particleviz_user_scene_"


class SceneError(ValueError):
    """Unknown scene name or a scene file that does not define a scene."""


def load_scene(spec: str) -> ModuleType:
    """The scene module for a built-in name or a path to a user's Python file."""
    if spec in SCENES:
        return importlib.import_module(f"{__name__}.{SCENES[spec]}")
    path = Path(spec)
    if path.suffix == ".py" or path.exists():
        if path.is_dir():
            raise SceneError(f"scene {spec} is a directory, not a scene file (.py)")
        if not path.is_file():
            raise SceneError(f"scene file not found: {spec}")
        name = f"{USER_SCENE_PREFIX}{path.stem}"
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


def default_steps(module: ModuleType) -> int:
    """How many steps ``particleviz run`` takes of the scene: its ``DEFAULT_STEPS``, else 1000."""
    return int(getattr(module, "DEFAULT_STEPS", 1000))


def default_every(module: ModuleType) -> int:
    """Every how many steps ``particleviz run`` records the scene: its ``DEFAULT_EVERY``, else 1."""
    return int(getattr(module, "DEFAULT_EVERY", 1))


def scene_name(spec: str) -> str:
    """The short name used for default output files."""
    return spec if spec in SCENES else Path(spec).stem


def describe() -> list[tuple[str, str]]:
    """(name, one-line description) for every built-in scene."""
    return [(name, load_scene(name).DESCRIPTION) for name in SCENES]
