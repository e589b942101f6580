"""Defaults and help text of the config dataclasses, for everything that offers them again.

The dataclasses (``QConfig``, ``ExperimentConfig``, ``SynthesisConfig``) are the one place a
default and its meaning are written: each field is an :func:`option` with its help in the
field's metadata, and :func:`documented` writes the docstring's Google-style ``Attributes:``
section from it. The command line, the explorer and sweep configs read both from here, as
CleanRL's command line reads its ``Args`` dataclass.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def defaults(cls) -> dict[str, Any]:
    """Every field's default (default factories called)."""
    return {f.name: getattr(cls(), f.name) for f in dataclasses.fields(cls)}


def field_default(cls, name: str) -> Any:
    """One field's default, without making an instance (so a default factory of another field,
    which may import a heavy module, is not called)."""
    f = next(f for f in dataclasses.fields(cls) if f.name == name)
    return f.default_factory() if f.default is dataclasses.MISSING else f.default


def option(default: Any = dataclasses.MISSING, *, help: str, default_factory: Any = dataclasses.MISSING):
    """A config field with its help text in the field's metadata (the one place it is written)."""
    return dataclasses.field(default=default, default_factory=default_factory, metadata={"help": help})


def documented(cls):
    """Class decorator (inside ``@dataclass``'s result): appends the Google-style ``Attributes:``
    section to the docstring, one line per field, from each field's help."""
    lines = [f"        {f.name}: {f.metadata['help']}" for f in dataclasses.fields(cls) if "help" in f.metadata]
    cls.__doc__ = (cls.__doc__ or "").rstrip() + "\n\n    Attributes:\n" + "\n".join(lines) + "\n"
    return cls


def help_text(cls) -> dict[str, str]:
    """Each field's help, from its metadata (:func:`option`)."""
    return {f.name: f.metadata["help"] for f in dataclasses.fields(cls) if "help" in f.metadata}


def add_arguments(
    parser, cls, flags: dict[str, str], types: dict[str, type] | None = None, choices: dict | None = None
) -> None:
    """``parser.add_argument(flag, default=<field default>, help=<field help>)`` per field
    (``choices`` per field where it has a fixed set of values)."""
    helps = help_text(cls)
    for name, flag in flags.items():
        value = field_default(cls, name)
        kind = (types or {}).get(name, type(value))
        extra = {"choices": choices[name]} if choices and name in choices else {}
        parser.add_argument(flag, type=kind, default=value, help=f"{helps.get(name, '')} (default {value})", **extra)


def given(cls, **values):
    """``cls(**values)`` without the values that are None: a notebook parameter left at None
    takes the dataclass's default."""
    return cls(**{k: v for k, v in values.items() if v is not None})
