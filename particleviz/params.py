"""Scene parameters from the command line: what a scene's ``build()`` accepts, and parsing ``NAME=VALUE``.

A scene's parameters are the keyword arguments of its ``build()`` other than ``seed``, ``dt`` and
``integrator`` (those have their own flags). Values are Python literals (``3``, ``2.5e3``, ``True``,
``(0, 1)``, ``'text'``) parsed with :func:`ast.literal_eval`; anything that is not a literal is kept as
the plain string, so ``--set mode=fast`` passes ``"fast"``.

Each value is checked before ``build()`` runs (:func:`check_values`), with one line naming the parameter:

- its **type** from ``build()``'s annotation: ``int`` (an integer, not a bool), ``float`` (a finite
  number), ``bool``, ``str``; ``X | None`` also takes None; other annotations are not checked;
- its **limits** from the scene's ``LIMITS`` dict: an interval as text, ``"[1, 10000]"``, ``"(0, inf)"``
  (square brackets include the end, round ones exclude it), or a list of the allowed values,
  ``["direct", "barnes_hut"]``;
- conditions on several parameters from the scene's ``REQUIRES``: ``[(expression, why), ...]``, e.g.
  ``("length > span", "the chain is longer than the distance between its pins")``, evaluated on the
  parameters (the defaults for those not given).
"""

from __future__ import annotations

import ast
import inspect
import itertools
import math
import numbers
import re
import types
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import Any, Union, get_args, get_origin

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
    """One line per parameter, ``name: type = default, limits`` (as ``particleviz list --params`` prints
    them), then one per condition of ``REQUIRES``."""
    signature = inspect.signature(module.build)
    specs = parameter_specs(module)
    lines = []
    for name in scene_parameters(module)[0]:
        p = signature.parameters[name]
        annotation = "" if p.annotation is inspect.Parameter.empty else f": {_annotation(p.annotation)}"
        default = "" if p.default is inspect.Parameter.empty else f" = {p.default!r}"
        limits = specs[name].limits()
        lines.append(f"{name}{annotation}{default}" + (f", {limits}" if limits else ""))
    for expression, why in _requires(module):
        lines.append(f"requires {expression} ({why})")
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


# ---------------------------------------------------------------------------------------- types, limits
_INTERVAL = re.compile(r"\s*([\[(])\s*([^,\s]+)\s*,\s*([^,\s]+)\s*([\])])\s*")
_KINDS = {"int": int, "float": float, "bool": bool, "str": str}
_WHAT = {int: "an integer", float: "a finite number", bool: "True or False", str: "a text ('...')"}


@dataclass(frozen=True)
class Interval:
    """``low`` to ``high``, each end included or not (``"[1, 10]"``, ``"(0, inf)"``)."""

    low: float
    high: float
    low_closed: bool
    high_closed: bool
    text: str

    @classmethod
    def parse(cls, text: str) -> Interval:
        m = _INTERVAL.fullmatch(text)
        if not m:
            raise ValueError(f"not an interval like '[1, 10]' or '(0, inf)': {text!r}")
        low, high = float(m.group(2)), float(m.group(3))
        if math.isnan(low) or math.isnan(high) or low > high:
            raise ValueError(f"an empty interval: {text!r}")
        return cls(low, high, m.group(1) == "[", m.group(4) == "]", text.strip())

    def __contains__(self, value: Any) -> bool:
        # compared as it is, not as a float: an int too large for a float is still out of range, not
        # an OverflowError; a NaN is in no interval
        above = value >= self.low if self.low_closed else value > self.low
        below = value <= self.high if self.high_closed else value < self.high
        return bool(above and below)


@dataclass(frozen=True)
class ParameterSpec:
    """What a scene parameter takes: ``kind`` (int, float, bool, str or None = unchecked), whether None
    is allowed, and its limits (an :class:`Interval` or the allowed ``choices``)."""

    name: str
    kind: type | None
    optional: bool = False
    interval: Interval | None = None
    choices: tuple[Any, ...] | None = None

    def limits(self) -> str:
        """``in [1, 10000]``, ``one of 'direct', 'auto'`` or ``""``."""
        if self.interval is not None:
            return f"in {self.interval.text}"
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        return ""

    def problem(self, value: Any) -> str | None:
        """Why ``value`` is not one this parameter takes (None: it is)."""
        if value is None and self.optional:
            return None
        if self.kind is not None and not _is_kind(value, self.kind):
            return "expected " + _WHAT[self.kind] + " or None" * self.optional
        if self.choices is not None and not any(_same(value, c) for c in self.choices):
            return f"expected {self.limits()}"
        if self.interval is not None:
            if not isinstance(value, numbers.Real) or isinstance(value, bool) or value not in self.interval:
                return f"expected a value {self.limits()}"
        return None


def _is_kind(value: Any, kind: type) -> bool:
    if kind is bool:
        return isinstance(value, bool)
    if isinstance(value, bool):
        return False
    if kind is int:
        return isinstance(value, numbers.Integral)
    if kind is float:
        try:
            return isinstance(value, numbers.Real) and math.isfinite(float(value))
        except OverflowError:  # an int beyond the floats
            return False
    return isinstance(value, kind)


def _same(value: Any, choice: Any) -> bool:
    return type(value) is type(choice) and value == choice


def _kind(annotation: Any) -> tuple[type | None, bool]:
    """``(kind, optional)`` of an annotation: ``"int"``, ``float | None``, ``Optional[str]``, ..."""
    if annotation is inspect.Parameter.empty:
        return None, False
    if isinstance(annotation, str):
        parts = [p.strip() for p in annotation.split("|")]
        optional = "None" in parts
        rest = [p for p in parts if p != "None"]
        if len(rest) == 1 and rest[0].startswith("Optional[") and rest[0].endswith("]"):
            rest, optional = [rest[0][9:-1].strip()], True
        return (_KINDS.get(rest[0]) if len(rest) == 1 else None), optional
    if get_origin(annotation) in (Union, types.UnionType):
        args = get_args(annotation)
        others = [a for a in args if a is not type(None)]
        kind = others[0] if len(others) == 1 and others[0] in _WHAT else None
        return kind, len(others) < len(args)
    return (annotation if annotation in _WHAT else None), False


def parameter_specs(module: ModuleType) -> dict[str, ParameterSpec]:
    """``{name: ParameterSpec}`` for the named parameters of the scene's ``build()``, from its annotations
    and ``LIMITS`` (see the module docstring).

    Raises:
        ValueError: a ``LIMITS`` entry that is malformed or names no parameter (the scene's mistake).
    """
    signature = inspect.signature(module.build)
    params = scene_parameters(module)[0]
    limits = getattr(module, "LIMITS", None) or {}
    for name in limits:
        if name not in params:
            raise ValueError(f"{module.__name__}.LIMITS[{name!r}]: build() has no parameter {name!r}")
    specs = {}
    for name in params:
        kind, optional = _kind(signature.parameters[name].annotation)
        limit = limits.get(name)
        try:
            interval = Interval.parse(limit) if isinstance(limit, str) else None
        except ValueError as exc:
            raise ValueError(f"{module.__name__}.LIMITS[{name!r}]: {exc}") from None
        choices = tuple(limit) if isinstance(limit, (list, tuple)) else None
        if limit is not None and interval is None and choices is None:
            raise ValueError(f"{module.__name__}.LIMITS[{name!r}]: expected an interval text or a list of "
                             f"values, got {limit!r}")
        specs[name] = ParameterSpec(name, kind, optional, interval, choices)
    return specs


def _requires(module: ModuleType) -> list[tuple[str, str]]:
    return [(str(e), str(why)) for e, why in getattr(module, "REQUIRES", None) or ()]


def _brief(value: Any, width: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def _shown(value: Any, kind: type | None) -> str:
    text = _brief(value)
    if isinstance(value, str) and kind is not str:
        text = f"the text {text} (values are Python literals: 3, 2.5, True, 'text')"
    return text


def check_values(module: ModuleType, scene: str, values: Mapping[str, Any], flag: str = "--set") -> None:
    """A one-line :class:`ParameterError` for the first value its parameter does not take (its type,
    its ``LIMITS``) or, with the others at their defaults, a ``REQUIRES`` condition it breaks."""
    check_grid(module, scene, {k: [v] for k, v in values.items()}, {}, flag)


def check_grid(module: ModuleType, scene: str, grid: Mapping[str, Sequence[Any]],
               fixed: Mapping[str, Any], flag: str = "--grid") -> None:
    """:func:`check_values` for every value of a sweep's ``grid`` (and its ``--set`` values ``fixed``),
    and the ``REQUIRES`` conditions for every combination of them."""
    specs = parameter_specs(module)
    axes = [(flag, grid), ("--set", {k: [v] for k, v in fixed.items()})]
    for which, values in axes:
        for name, options in values.items():
            spec = specs.get(name)
            if spec is None:  # a name only **kwargs takes: unchecked
                continue
            for value in options:
                why = spec.problem(value)
                if why:
                    raise ParameterError(f"{which} {name}={_brief(value)}: scene {scene}'s {name}: {why}, "
                                         f"got {_shown(value, spec.kind)}")
    requires = _requires(module)
    if not requires:
        return
    defaults = {n: d for n, d in scene_parameters(module)[0].items() if d is not inspect.Parameter.empty}
    names = [*grid, *fixed]
    for combination in itertools.product(*grid.values(), *([v] for v in fixed.values())):
        given = dict(zip(names, combination, strict=True))
        params = {**defaults, **given}
        for expression, why in requires:
            try:
                holds = bool(eval(expression, {"__builtins__": {}}, params))  # noqa: S307 - the scene's text
            except Exception:  # noqa: BLE001 - a value of the wrong type: its own check said so
                holds = True
            if not holds:
                used = [n for n in params if re.search(rf"\b{n}\b", expression)]
                shown = " ".join(f"{n}={params[n]!r}" for n in used if n in given)
                kept = ", ".join(f"{n} = {params[n]!r}" for n in used if n not in given)
                which = flag if any(n in grid for n in used) else "--set"
                raise ParameterError(f"{which} {shown}: scene {scene} requires {expression} ({why}"
                                     + (f"; {kept}, its default" if kept else "") + ")")
