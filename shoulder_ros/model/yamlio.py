"""YAML loading with YAML 1.2 floats (PyYAML's 1.1 resolver reads ``1.0e5`` as a string)."""
from __future__ import annotations

import re
from typing import Any

import yaml

__all__ = ["safe_load", "safe_load_file"]


class _Loader(yaml.SafeLoader):
    """SafeLoader that resolves ``1e5``, ``1.0e5`` and ``.5e-3`` as floats."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def safe_load(text: str) -> Any:
    """Parse YAML text safely."""
    return yaml.load(text, Loader=_Loader)  # noqa: S506 - SafeLoader subclass


def safe_load_file(path: str) -> Any:
    """Parse a YAML file safely."""
    with open(path, "r", encoding="utf-8") as fh:
        return safe_load(fh.read())
