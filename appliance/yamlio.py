"""YAML loading that remembers where each key stands, so validation errors can
name the key path *and* the file line (used by configuration and catalogue)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pydantic
import yaml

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


def _walk(node: yaml.Node, path: KeyPath, lines: dict[KeyPath, int], duplicates: list[str]) -> None:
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
            _walk(value_node, path + (key,), lines, duplicates)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            lines[path + (i,)] = item.start_mark.line + 1
            _walk(item, path + (i,), lines, duplicates)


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
        _walk(root, (), lines, duplicates)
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
