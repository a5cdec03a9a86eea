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


def _walk(node: yaml.Node, path: KeyPath, lines: dict[KeyPath, int]) -> None:
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            key = key_node.value
            lines[path + (key,)] = key_node.start_mark.line + 1
            _walk(value_node, path + (key,), lines)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            lines[path + (i,)] = item.start_mark.line + 1
            _walk(item, path + (i,), lines)


def load_located(text: str, source: str) -> LocatedYaml:
    """Parse YAML text; a syntax error becomes a ConfigError naming file and line."""
    try:
        data = yaml.safe_load(text)
        root = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{source}:{mark.line + 1}" if mark is not None else source
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(f"{where}: YAML syntax error: {problem}") from exc
    lines: dict[KeyPath, int] = {(): 1}
    if root is not None:
        _walk(root, (), lines)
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
        problems.append(f"{where}: {format_location(loc)}: {msg}")
    return problems


def validate_located(model: type[pydantic.BaseModel], doc: LocatedYaml, what: str,
                     error_type: type[ConfigError] = ConfigError) -> Any:
    """Validate a located document into ``model`` or raise ``error_type`` listing every problem."""
    data = doc.data if doc.data is not None else {}
    if not isinstance(data, dict):
        raise error_type(f"{doc.source}:1: {what} must be a mapping of keys, got {type(data).__name__}")
    try:
        return model.model_validate(data)
    except pydantic.ValidationError as exc:
        problems = validation_problems(exc, doc)
        raise error_type(f"{doc.source}: invalid {what}:\n  " + "\n  ".join(problems), problems) from exc
