"""YAML loading that remembers where each key stands, so validation errors can
name the key path *and* the file line (used by configuration and catalogue)."""

from __future__ import annotations

import math
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Union

import pydantic
import yaml
from pydantic_core import PydanticCustomError
from pydantic_core.core_schema import ErrorType

from appliance.errors import ConfigError

KeyPath = tuple[str | int, ...]


@dataclass(frozen=True)
class LocatedYaml:
    data: Any
    lines: dict[KeyPath, int]  # key path -> 1-based line of the key (or item)
    source: str

    def line_of(self, path: KeyPath) -> int | None:
        """Line of the longest prefix of ``path`` that exists in the file."""
        for n in range(len(path), -1, -1):
            line = self.lines.get(tuple(path[:n]))
            if line is not None:
                return line
        return None


class _RecursiveAlias(Exception):
    def __init__(self, path: KeyPath, line: int) -> None:
        super().__init__(path, line)
        self.path, self.line = path, line


def _walk(node: yaml.Node, path: KeyPath, lines: dict[KeyPath, int], duplicates: list[str],
          open_nodes: set[int] | None = None, walked: set[int] | None = None) -> None:
    # open_nodes: the nodes being walked above this one; meeting one again is an alias used inside its anchor.
    # walked: the nodes walked already; an alias to one is not walked again (nested aliases would
    # multiply the walk exponentially; its keys' lines are those under the anchor's own path).
    open_nodes = set() if open_nodes is None else open_nodes
    walked = set() if walked is None else walked
    if id(node) in open_nodes:
        raise _RecursiveAlias(path, lines.get(path, node.start_mark.line + 1))
    if not isinstance(node, (yaml.MappingNode, yaml.SequenceNode)) or id(node) in walked:
        return
    open_nodes.add(id(node))
    try:
        _walk_children(node, path, lines, duplicates, open_nodes, walked)
    finally:
        open_nodes.discard(id(node))
    walked.add(id(node))


def _walk_children(node: yaml.Node, path: KeyPath, lines: dict[KeyPath, int], duplicates: list[str],
                   open_nodes: set[int], walked: set[int]) -> None:
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            key = key_node.value
            line = key_node.start_mark.line + 1
            if path + (key,) in lines:
                # PyYAML silently keeps the last value; a repeated key is almost always a mistake.
                duplicates.append(f"{line}: {format_location(path + (key,))}: "
                                  f"key repeated (first at line {lines[path + (key,)]})")
                continue
            lines[path + (key,)] = line
            _walk(value_node, path + (key,), lines, duplicates, open_nodes, walked)
    else:
        for i, item in enumerate(node.value):
            lines[path + (i,)] = item.start_mark.line + 1
            _walk(item, path + (i,), lines, duplicates, open_nodes, walked)


def _path_at_error(text: str) -> KeyPath:
    """The key path being parsed when the YAML parser stopped (best effort, for the message)."""
    stack: list[list] = []  # [kind, current key or index, expecting a key]
    try:
        for event in yaml.parse(text, Loader=yaml.SafeLoader):
            top = stack[-1] if stack else None
            is_value = top is not None and not (top[0] == "map" and top[2])
            if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
                if top is not None and top[0] == "seq":
                    top[1] += 1
                elif top is not None:
                    top[2] = True  # after this value, a key follows
                stack.append(["map", None, True] if isinstance(event, yaml.MappingStartEvent) else ["seq", -1, False])
            elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
                stack.pop()
            elif isinstance(event, (yaml.ScalarEvent, yaml.AliasEvent)) and top is not None:
                if top[0] == "seq":
                    top[1] += 1
                elif is_value:
                    top[2] = True
                else:
                    top[1], top[2] = getattr(event, "value", None), False
    except yaml.YAMLError:
        pass
    return tuple(entry[1] for entry in stack if entry[1] is not None and entry[1] != -1)


def load_located(text: str, source: str) -> LocatedYaml:
    """Parse YAML text; a syntax error becomes a ConfigError naming file, line and key path."""
    try:
        data = yaml.safe_load(text)
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except RecursionError:  # PyYAML parses nested collections recursively
        raise ConfigError(f"{source}: YAML nested too deeply to read") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        problem = getattr(exc, "problem", None) or str(exc)
        context, context_mark = getattr(exc, "context", None), getattr(exc, "context_mark", None)
        if context and context_mark is not None and mark is not None and context_mark.line != mark.line:
            problem += f" ({context} started at line {context_mark.line + 1})"
        path = _path_at_error(text)
        key = f"{format_location(path)}: " if path else ""
        raise ConfigError(f"{where}: {key}YAML syntax error: {problem}") from exc
    lines: dict[KeyPath, int] = {(): 1}
    duplicates: list[str] = []
    if root is not None:
        try:
            _walk(root, (), lines, duplicates)
        except _RecursiveAlias as exc:
            # PyYAML builds a structure that contains itself; validating it would recurse without end.
            raise ConfigError(f"{source}:{exc.line}: {format_location(exc.path)}: recursive YAML alias "
                              f"(an anchor used inside itself)") from None
        except RecursionError:
            raise ConfigError(f"{source}: YAML nested too deeply to read") from None
    if duplicates:
        problems = [f"{source}:{d}" for d in duplicates]
        raise ConfigError(f"{source}: repeated keys:\n  " + "\n  ".join(problems), problems)
    return LocatedYaml(data, lines, source)


def read_located(path: Path) -> LocatedYaml:
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text: {exc}") from exc
    return load_located(text, str(path))


def format_location(loc: KeyPath) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out or "(top level)"


def validation_problems(exc: pydantic.ValidationError, doc: LocatedYaml, prefix: KeyPath = ()) -> list[str]:
    """One line per problem: ``file:line: key.path: message``."""
    problems = []
    for err in exc.errors(include_url=False):
        # Drop pydantic's union/tag markers that are not keys of the document.
        loc = prefix + tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-")))
        line = doc.line_of(loc)
        where = f"{doc.source}:{line}" if line else doc.source
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key (not allowed here)"
        elif err["type"] in ("value_error", "assertion_error") and "error" in err.get("ctx", {}):
            msg = str(err["ctx"]["error"])  # our own message, without pydantic's "Value error, " prefix
        problems.append((line or 0, f"{where}: {format_location(loc)}: {msg}"))
    problems.sort(key=lambda p: p[0])  # reading order of the file
    return [text for _, text in problems]


def validate_located(model: type[pydantic.BaseModel], doc: LocatedYaml, what: str,
                     error_type: type[ConfigError] = ConfigError, context: dict[str, Any] | None = None) -> Any:
    """Validate a located document into ``model`` or raise ``error_type`` listing every problem.

    ``context`` is passed to pydantic validators (configuration: the folder relative paths start from)."""
    data = doc.data if doc.data is not None else {}
    if not isinstance(data, dict):
        raise error_type(f"{doc.source}:1: {what} must be a mapping of keys, got {type(data).__name__}")
    try:
        return model.model_validate(data, context=context)
    except pydantic.ValidationError as exc:
        problems = validation_problems(exc, doc)
        raise error_type(f"{doc.source}: invalid {what}:\n  " + "\n  ".join(problems), problems) from exc


# --- numbers are numbers ---------------------------------------------------------------------------
# pydantic's lax mode turns `true` into 1, "300" into 300.0 and "yes" or 1 into True; in a YAML file
# each is a mistake (a yes/no where a count belongs, a quoted value), so integer and number fields
# take (finite) numbers only and yes/no fields true or false only.

_ERROR_TYPES = frozenset(typing.get_args(ErrorType))


def _reads_as_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _mistyped(annotation: Any, value: Any, loc: KeyPath, out: list[tuple[KeyPath, str]]) -> None:
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is Annotated:
        _mistyped(args[0], value, loc, out)
    elif annotation is bool:
        if isinstance(value, (int, float, str)) and not isinstance(value, bool):
            got = f"the string {value!r}" if isinstance(value, str) else f"{value!r} (a number)"
            out.append((loc, f"expected true or false, got {got}"))
    elif annotation in (int, float):
        what = "an integer" if annotation is int else "a number"
        if isinstance(value, bool):
            out.append((loc, f"expected {what}, got {str(value).lower()} (a yes/no value)"))
        elif isinstance(value, str) and _reads_as_number(value):  # other strings pydantic refuses itself
            out.append((loc, f"expected {what}, got the string {value!r} (write numbers without quotes)"))
        elif isinstance(value, float) and not math.isfinite(value):  # NaN would pass every range check
            out.append((loc, f"expected a finite number, got {value}"))
    elif origin in (Union, types.UnionType):
        others = [a for a in args if a is not type(None)]
        if len(others) == 1:
            _mistyped(others[0], value, loc, out)
        elif all(a in (int, float) for a in others):
            _mistyped(float, value, loc, out)
    elif isinstance(annotation, type) and issubclass(annotation, pydantic.BaseModel):
        if issubclass(annotation, YamlModel) or not isinstance(value, dict):
            return  # a YamlModel checks its own fields
        for name, field in annotation.model_fields.items():
            key = field.alias or name
            if key in value:
                _mistyped(field.annotation, value[key], loc + (key,), out)
    elif origin in (list, set, frozenset) and isinstance(value, list) and args:
        for i, item in enumerate(value):
            _mistyped(args[0], item, loc + (i,), out)
    elif origin is tuple and isinstance(value, list) and args:
        items = [args[0]] * len(value) if len(args) == 2 and args[1] is Ellipsis else args
        for i, (item_type, item) in enumerate(zip(items, value)):
            _mistyped(item_type, item, loc + (i,), out)
    elif origin is dict and isinstance(value, dict) and len(args) == 2:
        for key, item in value.items():
            _mistyped(args[1], item, loc + (key,), out)


def validate_numbers(annotation: Any, value: Any, validate: Callable[[Any], Any]) -> Any:
    """``validate(value)``, with a problem for each yes/no value or quoted number given for an
    integer or number field and each number or string given for a yes/no field, reported together
    with validate's own problems (at such a key instead of what validate made of the value: `false`
    is not "greater than 0")."""
    wrong: list[tuple[KeyPath, str]] = []
    _mistyped(annotation, value, (), wrong)
    if not wrong:
        return validate(value)
    details: list[Any] = [{"type": PydanticCustomError("number_type", "{msg}", {"msg": msg}), "loc": loc,
                           "input": None} for loc, msg in wrong]
    try:
        validate(value)
    except pydantic.ValidationError as exc:
        named = {loc for loc, _ in wrong}
        for err in exc.errors(include_url=False):
            if tuple(err["loc"]) in named:
                continue
            kind = err["type"] if err["type"] in _ERROR_TYPES else PydanticCustomError(err["type"], "{msg}",
                                                                                        {"msg": err["msg"]})
            details.append({"type": kind, "loc": err["loc"], "input": err.get("input"), "ctx": err.get("ctx") or {}})
    raise pydantic.ValidationError.from_exception_data("numbers", details)


class YamlModel(pydantic.BaseModel):
    """Base of the models read from YAML files: integer and number fields take numbers, not
    true/false or quoted strings, and yes/no fields true or false (see validate_numbers). Plugin
    ``Options`` models need not derive from it: appliance.config checks them with validate_numbers."""

    @pydantic.field_validator("*", mode="wrap")
    @classmethod
    def _numbers_are_numbers(cls, value: Any, handler: pydantic.ValidatorFunctionWrapHandler,
                             info: pydantic.ValidationInfo) -> Any:
        field = cls.model_fields.get(info.field_name or "")
        return handler(value) if field is None else validate_numbers(field.annotation, value, handler)
