"""The one check of user-given options (``--feature-opt``, ``--matcher-opt``,
``--retrieval-opt``, ``--db-retrieval-opt``, ``--search-opt``, ``--dataset-opt``, a scene
file's table): against the keyword parameters of the function, class or dataclass that
takes them, so that every flag says what is wrong the same way, in one line, before any work.
"""

from __future__ import annotations

import inspect
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from .errors import ConfigError

Built = TypeVar("Built")

_WORDS = {
    float: "a number",
    int: "an integer",
    bool: "true or false",
    str: "a text",
    Path: "a path",
    type(None): "null",
}


def _describe(hint: Any) -> str:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(_describe(arg) for arg in typing.get_args(hint))
    if typing.get_origin(hint) in (tuple, list, Sequence):
        return f"a list of {_describe(typing.get_args(hint)[0])}"
    return _WORDS.get(hint, getattr(hint, "__name__", str(hint)))


def _fits(value: Any, hint: Any) -> bool:
    """Whether a JSON-parsed option value fits a type annotation (the ones options use);
    an annotation it does not know (``Any``, a string it could not resolve) takes anything."""
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        return any(_fits(value, arg) for arg in typing.get_args(hint))
    if origin in (tuple, list, Sequence):
        return isinstance(value, (list, tuple)) and all(_fits(v, typing.get_args(hint)[0]) for v in value)
    if origin is not None:
        return not isinstance(origin, type) or isinstance(value, origin)
    if hint is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is Path:
        return isinstance(value, (str, Path))
    if hint is type(None):
        return value is None
    return hint is Any or not isinstance(hint, type) or isinstance(value, hint)


def _signature(target: Callable[..., Any]) -> inspect.Signature | None:
    """``target``'s signature with its annotations resolved, or left as text (then no type
    is checked) where one names what only type checkers import; ``None`` for a target that
    cannot be inspected (a builtin or C extension: its call decides)."""
    try:
        return inspect.signature(target, eval_str=True)
    except (TypeError, ValueError):
        return None
    except (NameError, AttributeError, SyntaxError):  # a name imported only for type checkers
        return inspect.signature(target)


def _option(parameter: inspect.Parameter) -> str:
    """``name (an integer, default 64)``: what the error lists for each valid option."""
    hint = parameter.annotation
    known = hint is not inspect.Parameter.empty and hint is not Any and not isinstance(hint, str)
    default = "required" if parameter.default is inspect.Parameter.empty else f"default {parameter.default!r}"
    return f"{parameter.name} ({_describe(hint)}, {default})" if known else f"{parameter.name} ({default})"


def check_options(target: Callable[..., Any], options: Mapping[str, Any], where: str) -> None:
    """``options`` against the keyword parameters of a function, class or dataclass (bind
    the ones that are not options first: ``functools.partial(load, self, data_root)``):
    unknown names, missing required ones and values of the wrong type are one
    :class:`ConfigError` that lists the valid options. ``where`` names the flag and the
    component (``--retrieval-opt of vlad``). A target that takes ``**options`` lets through
    the names it does not list: what it hands them to checks them with this function."""
    signature = _signature(target)
    if signature is None:
        return
    parameters = {
        name: p
        for name, p in signature.parameters.items()
        if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
    }
    takes_more = any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values())
    valid = ", ".join(_option(p) for p in parameters.values()) or "none"
    unknown = sorted(set(options) - set(parameters))
    if unknown and not takes_more:
        raise ConfigError(f"{where}: unknown option(s) {', '.join(unknown)}; valid: {valid}")
    missing = [name for name, p in parameters.items() if p.default is p.empty and name not in options]
    if missing:
        raise ConfigError(f"{where}: missing option(s) {', '.join(missing)}; valid: {valid}")
    for name, value in options.items():
        hint = parameters[name].annotation if name in parameters else Any
        if hint is not inspect.Parameter.empty and not _fits(value, hint):
            raise ConfigError(f"{where}: {name}={value!r} is not {_describe(hint)}; valid: {valid}")


def from_options(build: Callable[..., Built], options: Mapping[str, Any], where: str) -> Built:
    """``build(**options)`` (a config dataclass, most often) once :func:`check_options` has
    passed them."""
    check_options(build, options, where)
    return build(**options)
