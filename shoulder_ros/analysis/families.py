"""Building a :class:`ModelFamily` from a model configuration (YAML file or dict).

``model: single_axis`` -> :class:`shoulder_ros.analysis.single_axis.SingleAxisFamily`;
``model: shoulder`` (or no ``model:`` key) -> ``shoulder_ros.analysis.shoulder_family.ShoulderFamily.from_config``
(imported lazily). ``user_effects: [path.py, ...]`` (relative to the YAML's folder) and the CLI's
``--effect path.py`` name files outside the package holding user-written effect classes; this module
loads them by path (:func:`load_user_modules`) and hands them to the family.
"""
from __future__ import annotations

import importlib.util
import inspect
import sys
from pathlib import Path
from types import ModuleType
from typing import Any, Mapping, Sequence

from shoulder_ros.analysis.family import ModelFamily
from shoulder_ros.model.yamlio import safe_load_file

__all__ = ["load_family", "load_config", "load_user_modules", "load_user_effects", "save_config"]


def load_config(path_or_dict: str | Path | Mapping[str, Any]) -> tuple[dict[str, Any], Path]:
    """(config dict, base folder for relative paths)."""
    if isinstance(path_or_dict, Mapping):
        return dict(path_or_dict), Path.cwd()
    p = Path(path_or_dict)
    cfg = safe_load_file(str(p)) or {}
    if not isinstance(cfg, dict):
        raise ValueError(f"{p}: a model configuration must be a mapping")
    return cfg, p.resolve().parent


def load_user_modules(paths: Sequence[str | Path]) -> list[ModuleType]:
    """Import each file by path (importlib.util.spec_from_file_location); errors name the file."""
    mods = []
    for i, path in enumerate(paths):
        p = Path(path).resolve()
        if not p.is_file():
            raise FileNotFoundError(f"user effect file not found: {p}")
        name = f"shoulder_user_effect_{i}_{abs(hash(str(p)))}"
        spec = importlib.util.spec_from_file_location(name, p)
        if spec is None or spec.loader is None:
            raise ImportError(f"cannot import user effect file {p}")
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
        mods.append(mod)
    return mods


def load_user_effects(paths: Sequence[str | Path], base: type) -> list[type]:
    """Effect classes in the files: the module's ``EFFECTS`` list if defined, else every class
    defined in it that subclasses ``base`` and has an ``info`` attribute."""
    classes: list[type] = []
    for mod in load_user_modules(paths):
        found = list(getattr(mod, "EFFECTS", []))
        if not found:
            found = [c for _, c in inspect.getmembers(mod, inspect.isclass)
                     if issubclass(c, base) and c is not base and c.__module__ == mod.__name__
                     and hasattr(c, "info")]
        if not found:
            raise ValueError(f"{mod.__file__}: no effect class (subclass of {base.__name__} with `info`)")
        classes.extend(found)
    return classes


def load_family(path_or_dict: str | Path | Mapping[str, Any], extra_effects: Sequence[str | Path] = ()) -> ModelFamily:
    """The ModelFamily the configuration describes; ``extra_effects`` are more user-effect files."""
    cfg, base_dir = load_config(path_or_dict)
    paths = [str((base_dir / p).resolve()) for p in (cfg.get("user_effects") or [])]
    paths += [str(Path(p).resolve()) for p in extra_effects]
    paths = list(dict.fromkeys(paths))
    kind = cfg.get("model", "shoulder")
    if kind == "single_axis":
        from shoulder_ros.analysis.single_axis import AxisEffect, SingleAxisFamily

        return SingleAxisFamily.from_config(cfg, user_effects=load_user_effects(paths, AxisEffect),
                                            user_effect_paths=paths)
    if kind == "shoulder":
        from shoulder_ros.analysis.shoulder_family import ShoulderFamily  # the lead's module

        cfg = dict(cfg)
        cfg["user_effects"] = paths
        return ShoulderFamily.from_config(cfg)
    raise ValueError(f"unknown model family {kind!r} (expected 'single_axis' or 'shoulder')")


def save_config(family: ModelFamily, path: str | Path) -> None:
    """Write ``family.to_config()`` as YAML."""
    import yaml

    Path(path).write_text(yaml.safe_dump(family.to_config(), sort_keys=False), encoding="utf-8")
