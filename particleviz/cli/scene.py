"""The scene a command names: loading it, its ``--set`` parameters, building its simulation, and
``particleviz list``, which lists the scenes and their parameters."""

from __future__ import annotations

import argparse
import sys
from types import ModuleType
from typing import Any

from .. import scenes
from .errors import CliError, RunFailed, debug_enabled, raised_in_user_code, user_traceback


def load_scene(spec: str) -> ModuleType:
    try:
        return scenes.load_scene(spec)
    except scenes.SceneError as exc:
        raise CliError(str(exc)) from None
    except Exception as exc:  # a user's scene file that fails to import (SyntaxError, ImportError, ...)
        raise CliError(f"cannot load scene file {spec}: {type(exc).__name__}: {exc}") from None


def scene_params(module: ModuleType, spec: str, items: list[str]) -> dict[str, Any]:
    """The ``--set NAME=VALUE`` items checked against the scene's ``build()``."""
    from ..params import ParameterError, check_parameters, check_values, parse_sets

    name = scenes.scene_name(spec)
    try:
        params = parse_sets(items)
        check_parameters(module, name, params)
        check_values(module, name, params)
    except ParameterError as exc:
        raise CliError(str(exc)) from None
    except ValueError as exc:  # the scene's own LIMITS are malformed
        raise CliError(f"scene {name}: {exc}") from None
    return params


def build_scene(module: ModuleType, name: str, args: argparse.Namespace, params: dict[str, Any]) -> Any:
    """``module.build(...)`` with the ``--set`` parameters; an error in the scene's own code shows its
    traceback (exit 1), a bad argument the scene passed to particleviz stays a one-line error (exit 2)."""
    try:
        return module.build(seed=args.seed, dt=args.dt, integrator=args.integrator, **params)
    except Exception as exc:
        if isinstance(exc, (ValueError, TypeError)) and not raised_in_user_code(exc) and not debug_enabled():
            raise CliError(f"scene {name}: {type(exc).__name__}: {exc}") from None
        print(user_traceback(exc), file=sys.stderr, flush=True)
        raise RunFailed(f"scene {name}: build() raised {type(exc).__name__}: {exc} (the traceback above "
                        "shows where; nothing was recorded)") from None


def cmd_list(args: argparse.Namespace) -> int:
    if args.params is not None:
        return _list_params(args.params)
    for name, description in scenes.describe():
        print(f"{name:<10} {description}")
    return 0


def _list_params(spec: str) -> int:
    from ..params import describe_parameters, scene_parameters

    module = load_scene(spec)
    try:
        lines = describe_parameters(module)
    except ValueError as exc:  # the scene's own LIMITS are malformed
        raise CliError(f"scene {scenes.scene_name(spec)}: {exc}") from None
    for line in lines:
        print(line)
    takes_any = scene_parameters(module)[1]
    if takes_any:
        others = "other names" if lines else "any names besides seed, dt and integrator"
        print(f"**kwargs: build() also takes {others}, passed to it unchecked")
    elif not lines:
        print(f"particleviz: scene {scenes.scene_name(spec)} has no parameters besides seed, dt "
              "and integrator", file=sys.stderr)
    return 0
