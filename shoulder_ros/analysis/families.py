"""Building a :class:`ModelFamily` from a model configuration (YAML file or dict).

``--model`` is a YAML path or the name of a shipped model (``nominal``, ``full``, ``emps_initial``
...: ``msg_config/models/<name>.yaml`` in the source tree or the installed share directory,
:func:`shipped_models`).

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

__all__ = ["load_family", "load_config", "load_user_modules", "load_user_effects", "save_config",
           "shipped_models", "resolve_model_path", "describe_improvement"]


def _models_dir() -> Path:
    from shoulder_ros.model.parameters import config_dir  # source tree or share/shoulder_ros/msg_config

    return Path(config_dir()) / "models"


def shipped_models() -> list[str]:
    """Names of the model configurations shipped in ``msg_config/models``."""
    d = _models_dir()
    return sorted(p.stem for p in d.glob("*.yaml")) if d.is_dir() else []


def resolve_model_path(name_or_path: str | Path) -> Path:
    """A YAML path as given if it exists, else the shipped model of that name
    (``msg_config/models/<name>.yaml``); FileNotFoundError naming the shipped models otherwise."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    if p.suffix.lower() not in (".yaml", ".yml") and len(p.parts) == 1:
        cand = _models_dir() / f"{p.name}.yaml"
        if cand.is_file():
            return cand
    raise FileNotFoundError(f"model {str(name_or_path)!r} not found: not a file, and not a shipped model "
                            f"(shipped: {', '.join(shipped_models()) or 'none found'})")


def load_config(path_or_dict: str | Path | Mapping[str, Any]) -> tuple[dict[str, Any], Path]:
    """(config dict, base folder for relative paths). A string is a YAML path or a shipped model's
    name (:func:`resolve_model_path`)."""
    if isinstance(path_or_dict, Mapping):
        return dict(path_or_dict), Path.cwd()
    p = resolve_model_path(path_or_dict)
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


def save_config(family: ModelFamily, path: str | Path, name: str | None = None,
                description: str | None = None) -> None:
    """Write ``family.to_config()`` as YAML, with ``name:`` and ``description:`` first when given
    (both families accept the two keys on reload: the shoulder model keeps them, the single-axis
    family ignores them)."""
    import yaml

    cfg = family.to_config()
    head: dict[str, Any] = {}
    if "model" in cfg:
        head["model"] = cfg.pop("model")
    if name is not None:
        cfg.pop("name", None)
        head["name"] = str(name)
    if description is not None:
        cfg.pop("description", None)
        head["description"] = str(description)
    Path(path).write_text(yaml.safe_dump({**head, **cfg}, sort_keys=False, width=100), encoding="utf-8")


def describe_improvement(start: str | Path, steps: Sequence[Mapping[str, Any]], data: str | Path,
                         when: str | None = None, fitted_base: bool = False) -> tuple[str, str]:
    """(name, description) of an improved model: what was added, with the fitted values, e.g.
    ``("nominal + payload + motor_friction", "nominal + payload (payload_kg 0.7 kg) + motor_friction
    (...); fitted by shoulder-analyze improve on data.csv 2026-12-17")``. ``start``: the starting
    model's name or path; ``steps``: the improve steps (``effect``, ``params``: dicts with ``effect``,
    ``name``, ``value``, ``unit``); ``when``: the date (default today, ISO)."""
    import datetime

    base = Path(str(start)).stem or str(start)
    latest: dict[tuple[str, str], Mapping[str, Any]] = {}
    for s in steps:
        for p in s.get("params") or []:
            latest[(str(p.get("effect")), str(p.get("name")))] = p
    added = [str(s["effect"]) for s in steps if s.get("effect")]
    pieces = []
    for eff in added:
        vals = [f"{p['name']} {float(p['value']):.4g} {p.get('unit', '')}".strip()
                for (e, _n), p in latest.items() if e == eff and p.get("value") is not None]
        pieces.append(f"{eff} ({', '.join(vals)})" if vals else eff)
    name = " + ".join([base] + added) if added else f"{base} (refitted)" if fitted_base else base
    when = when or datetime.date.today().isoformat()
    what = " + ".join([base] + pieces)
    notes = (["starting parameters refitted"] if fitted_base else []) + ([] if added else ["no effect added"])
    if notes:
        what += f" ({', '.join(notes)})"
    return name, f"{what}; fitted by shoulder-analyze improve on {Path(str(data)).name} {when}"
