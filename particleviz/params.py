"""Scene parameters from the command line: what a scene's ``build()`` accepts, and parsing ``NAME=VALUE``.

A scene's parameters are the keyword arguments of its ``build()`` other than ``seed``, ``dt`` and
``integrator`` (those have their own flags). Values are Python literals (``3``, ``2.5e3``, ``True``,
``(0, 1)``, ``'text'``) parsed with :func:`ast.literal_eval`; anything that is not a literal is kept as
the plain string, so ``--set mode=fast`` passes ``"fast"``.
"""

from __future__ import annotations

import ast
import inspect
from collections.abc import Iterable
from types import ModuleType
from typing import Any

#: build() arguments that have their own command-line flags
COMMON = ("seed", "dt", "integrator")
_FLAGS = {"--set": {"seed": "--seed", "dt": "--dt", "integrator": "--integrator"},
          "--grid": {"seed": "--seeds", "dt": "--dt", "integrator": "--integrator"}}


class ParameterError(ValueError):
    """A bad ``NAME=VALUE`` or a name the scene's ``build()`` does not take (a one-line message)."""


def scene_parameters(module: ModuleType) -> tuple[dict[str, Any], bool]:
    """``({name: default}, takes_any)`` for the scene's ``build()``.

    ``default`` is ``inspect.Parameter.empty`` for a parameter without one; ``takes_any`` is True when
    ``build()`` has ``**kwargs`` (then any name is passed through).
    """
    signature = inspect.signature(module.build)
    params: dict[str, Any] = {}
    takes_any = False
    for p in signature.parameters.values():
        if p.kind is inspect.Parameter.VAR_KEYWORD:
            takes_any = True
        elif p.kind in (inspect.Parameter.POSITIONAL_OR_KEYWORD, inspect.Parameter.KEYWORD_ONLY):
            if p.name not in COMMON:
                params[p.name] = p.default
    return params, takes_any


def describe_parameters(module: ModuleType) -> list[str]:
    """One line per parameter, ``name: type = default`` (as ``particleviz list --params`` prints them)."""
    signature = inspect.signature(module.build)
    lines = []
    for name in scene_parameters(module)[0]:
        p = signature.parameters[name]
        annotation = "" if p.annotation is inspect.Parameter.empty else f": {_annotation(p.annotation)}"
        default = "" if p.default is inspect.Parameter.empty else f" = {p.default!r}"
        lines.append(f"{name}{annotation}{default}")
    return lines


def _annotation(annotation: Any) -> str:
    return annotation if isinstance(annotation, str) else getattr(annotation, "__name__", str(annotation))


def parse_value(text: str) -> Any:
    """A Python literal (``ast.literal_eval``), or the plain string when ``text`` is not one."""
    try:
        return ast.literal_eval(text.strip())
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
        return text


def split_name(text: str, flag: str) -> tuple[str, str]:
    """``"NAME=REST"`` -> ``(NAME, REST)``; a one-line :class:`ParameterError` naming ``flag`` otherwise."""
    name, sep, rest = text.partition("=")
    name = name.strip()
    if not sep or not name.isidentifier():
        raise ParameterError(f"{flag} {text!r}: expected NAME=VALUE with NAME a Python identifier")
    return name, rest


def split_values(text: str) -> list[str]:
    """Split at the commas outside brackets and quotes.

    ``"1,2,(3, 4),'a,b'"`` -> ``['1', '2', '(3, 4)', "'a,b'"]``.
    """
    parts: list[str] = []
    depth, quote, start = 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            if ch == quote and text[i - 1] != "\\":
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    parts.append(text[start:])
    return [p.strip() for p in parts]


def parse_sets(items: Iterable[str]) -> dict[str, Any]:
    """``["k=3", "name=fast"]`` (from ``--set``) -> ``{"k": 3, "name": "fast"}``."""
    out: dict[str, Any] = {}
    for item in items:
        name, value = split_name(item, "--set")
        if name in out:
            raise ParameterError(f"--set {name}: given twice")
        out[name] = parse_value(value)
    return out


def parse_grid(items: Iterable[str]) -> dict[str, list[Any]]:
    """``["ks=100,1e3", "kd=0.1,1"]`` (from ``--grid``) -> ``{"ks": [100, 1000.0], "kd": [0.1, 1]}``.

    The order of the names and of each name's values is kept: it is the sweep's row order.
    """
    out: dict[str, list[Any]] = {}
    for item in items:
        name, rest = split_name(item, "--grid")
        if name in out:
            raise ParameterError(f"--grid {name}: given twice (list all its values in one --grid)")
        texts = split_values(rest)
        if any(t == "" for t in texts):
            raise ParameterError(f"--grid {item!r}: expected NAME=V1,V2,... with no empty value")
        values = [parse_value(t) for t in texts]
        keys = [repr(v) for v in values]
        if len(set(keys)) != len(keys):
            raise ParameterError(f"--grid {name}: a value is listed twice in {rest!r}")
        out[name] = values
    return out


def check_parameters(module: ModuleType, scene: str, names: Iterable[str], flag: str = "--set") -> None:
    """A one-line :class:`ParameterError` for a name ``build()`` does not take, listing the ones it does."""
    params, takes_any = scene_parameters(module)
    for name in names:
        if name in COMMON:
            use = _FLAGS.get(flag, _FLAGS["--set"])[name]
            raise ParameterError(f"{flag} {name}: use {use} for the {name}")
        if name not in params and not takes_any:
            known = ", ".join(
                f"{n}={d!r}" if d is not inspect.Parameter.empty else n for n, d in params.items()
            )
            listing = f"its parameters are {known}" if known else "it takes no parameters"
            raise ParameterError(f"{flag} {name}: scene {scene} has no parameter {name!r}; {listing} "
                                 f"(see particleviz list --params {scene})")
