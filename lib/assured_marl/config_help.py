"""Defaults and help text of the config dataclasses, for everything that offers them again.

The dataclasses (``QConfig``, ``ExperimentConfig``, ``RewardConfig``, ``SynthesisConfig``) are
the one place a default and its meaning are written: their Google-style ``Attributes:``
section documents every field. The command line, the explorer and sweep configs read both from
here, as CleanRL's command line reads its ``Args`` dataclass.
"""

from __future__ import annotations

import dataclasses
import re
from typing import Any


def defaults(cls) -> dict[str, Any]:
    """Every field's default (default factories called)."""
    return {f.name: getattr(cls(), f.name) for f in dataclasses.fields(cls)}


def field_default(cls, name: str) -> Any:
    """One field's default, without making an instance (so a default factory of another field,
    which may import a heavy module, is not called)."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return f.default_factory() if f.default is dataclasses.MISSING else f.default


def help_text(cls) -> dict[str, str]:
    """Each field's line(s) under ``Attributes:`` in the class docstring, joined into one."""
    doc = (cls.__doc__ or "").split("Attributes:", 1)
    out: dict[str, str] = {}
    name = None
    for line in doc[1].splitlines() if len(doc) == 2 else []:
        m = re.match(r"^\s{8}(\w+): (.*)$", line)
        if m:
            name = m.group(1)
            out[name] = m.group(2).strip()
        elif name and line.strip():
            out[name] += " " + line.strip()
    return out


def add_arguments(parser, cls, flags: dict[str, str], types: dict[str, type] | None = None) -> None:
    """``parser.add_argument(flag, default=<field default>, help=<field help>)`` per field."""
    helps = help_text(cls)
    for name, flag in flags.items():
        value = field_default(cls, name)
        kind = (types or {}).get(name, type(value))
        parser.add_argument(flag, type=kind, default=value, help=f"{helps.get(name, '')} (default {value})")


def given(cls, **values):
    """``cls(**values)`` without the values that are None: a notebook parameter left at None
    takes the dataclass's default."""
    return cls(**{k: v for k, v in values.items() if v is not None})
