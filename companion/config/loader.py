"""Read a YAML configuration file into a validated :class:`~companion.config.Config`.

The only module of ``companion.config`` that knows YAML: the layers below the application import
the schema (``companion.config``) and never a parser.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from companion.config.schema import Config, _join, config_from_dict
from companion.errors import ConfigError


def load_config(path: str | Path) -> Config:
    """Load and validate a YAML configuration file."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("", f"cannot read config file {p}: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError("", f"config file {p} is not UTF-8 text: {exc.reason} at byte {exc.start}") from exc
    try:
        _check_duplicates(yaml.compose(text, Loader=_StrictLoader), "")
        data = yaml.load(text, Loader=_StrictLoader)  # a SafeLoader subclass
    except _DuplicateKey as exc:
        raise ConfigError(exc.path, f"duplicate key in {p} (line {exc.line})") from exc
    except yaml.YAMLError as exc:
        raise ConfigError("", f"{p}: not valid YAML: {_one_line(exc)}") from exc
    if data is None:
        data = {}
    return config_from_dict(data)


def _one_line(exc: yaml.YAMLError) -> str:
    """PyYAML's message without its multi-line excerpt: the problem and where."""
    problem = getattr(exc, "problem", None) or getattr(exc, "context", None)
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    if problem is None:
        return " ".join(str(exc).split())
    where = "" if mark is None else f" at line {mark.line + 1}, column {mark.column + 1}"
    return f"{problem}{where}"


class _DuplicateKey(yaml.YAMLError):
    def __init__(self, path: str, line: int) -> None:
        super().__init__(f"{path}: duplicate key (line {line})")
        self.path = path
        self.line = line


def _check_duplicates(node: yaml.Node | None, path: str) -> None:
    """Reject a key given twice in one mapping, naming its full dotted path."""
    if isinstance(node, yaml.MappingNode):
        seen: set[str] = set()
        for key_node, value_node in node.value:
            key = str(getattr(key_node, "value", key_node))
            sub = _join(path, key)
            if key in seen:
                raise _DuplicateKey(sub, key_node.start_mark.line + 1)
            seen.add(key)
            _check_duplicates(value_node, sub)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            _check_duplicates(item, f"{path}[{i}]")


class _StrictLoader(yaml.SafeLoader):
    """SafeLoader that rejects duplicate keys and reads ``1e-6`` as a number (YAML 1.2 style)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise _DuplicateKey(str(key), key_node.start_mark.line + 1)
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


_StrictLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


