"""Every field of a config, with its value, type and docstring: what ``mtasp config show`` prints.

:func:`describe` walks a config tree depth first (sections in declaration order, inherited
fields first) and :func:`render_yaml` writes it as YAML whose comments are the field
docstrings and types, so the output is at once documentation and a config file that
``mtasp config validate`` (and ``--config``) accepts.
"""

from __future__ import annotations

import dataclasses
import textwrap
import typing
from dataclasses import dataclass
from typing import Any

import yaml

from mtasp.config.base import _type_name, field_docs, to_dict, unwrap

COMMENT_WIDTH = 96


@dataclass(frozen=True)
class FieldInfo:
    """One field of a config tree: ``section`` is true for a nested config (its value is not shown)."""

    path: str
    type: str
    doc: str
    value: Any
    section: bool = False

    @property
    def depth(self) -> int:
        return self.path.count(".")


def all_field_docs(cls: type) -> dict[str, str]:
    """Field docstrings of ``cls`` and of the config classes it inherits fields from."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            docs.update(field_docs(klass))
    return docs


def type_label(annotation: Any) -> str:
    """A short, readable type: ``int``, ``float | None``, ``one of 'none', 'final'``, ``list of int``."""
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(choice) for choice in typing.get_args(annotation))
    if origin is tuple:
        args = typing.get_args(annotation)
        inner = args[0] if len(args) == 2 and args[1] is Ellipsis else args[0] if args else Any
        return f"list of {type_label(inner)}"
    return _type_name(annotation).replace("NoneType", "None")


def describe(config: Any, prefix: str = "") -> list[FieldInfo]:
    """Every field of ``config`` (a config instance), sections before their fields, depth first."""
    config = unwrap(config)
    cls = type(config)
    hints, docs = typing.get_type_hints(cls), all_field_docs(cls)
    plain = to_dict(config)
    infos: list[FieldInfo] = []
    for f in dataclasses.fields(config):
        path = f"{prefix}.{f.name}" if prefix else f.name
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            infos.append(FieldInfo(path, _type_name(type(value)), docs.get(f.name, ""), None, section=True))
            infos += describe(value, path)
        else:
            infos.append(FieldInfo(path, type_label(hints[f.name]), docs.get(f.name, ""), plain[f.name]))
    return infos


def _comment(text: str, indent: str) -> list[str]:
    lines: list[str] = []
    for paragraph in [" ".join(block.split()) for block in text.split("\n\n")]:
        wrapped = textwrap.wrap(paragraph, COMMENT_WIDTH - len(indent) - 2) or [""]
        lines += [f"{indent}# {line}".rstrip() for line in wrapped]
    return lines


def render_yaml(config: Any, title: str = "") -> str:
    """``config`` as commented YAML: each key preceded by its docstring and type."""
    lines = _comment(title, "") if title else []
    for info in describe(config):
        indent = "  " * info.depth
        name = info.path.rsplit(".", 1)[-1]
        if info.section:
            lines += ["", *_comment(info.doc, indent), f"{indent}{name}:"]
            continue
        lines += _comment(f"{info.type}: {info.doc}" if info.doc else info.type, indent)
        value = yaml.safe_dump(info.value, default_flow_style=True, width=10_000).strip()
        value = value.removesuffix("\n...").removesuffix("...").strip()
        lines.append(f"{indent}{name}: {value}")
    return "\n".join(lines) + "\n"
