"""Which plant ``plant.model`` names: a shipped model, a Python file, or an installed plugin.

- a shipped name (:data:`~.wing_rock.SHIPPED`): ``"wing_rock_chowdhary"``;
- a file and a class: ``"path/to/my_plant.py:MyPlant"`` (the path relative to the current
  folder);
- an importable module and a class: ``"my_package.plants:MyPlant"``;
- the name of an entry point in the group :data:`ENTRY_POINT_GROUP` of an installed package
  (``[project.entry-points."clmpc.plants"] pendulum = "my_package.plants:Pendulum"``).

The object found is a :class:`~.plant_model.PlantModel` subclass (instantiated without
arguments) or an instance, and is checked by :func:`~.plant_model.check_model`; every failure,
including an exception raised by the plugin's own code while it is imported, is one
:class:`~.plant_model.PlantError` line. Loading a file runs its code, as ``python file.py``
would: a preset that names a file is a program.
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib
import importlib.metadata
import importlib.util
import sys
from dataclasses import dataclass
from pathlib import Path

from .plant_model import PlantError, PlantModel, check_model
from .wing_rock import DEFAULT_PLANT, SHIPPED

#: The entry-point group of installed plant plugins.
ENTRY_POINT_GROUP = "clmpc.plants"

_CACHE: dict[str, PlantModel] = {}


@dataclass(frozen=True, slots=True)
class Available:
    """One plant ``clmpc plants`` lists.

    Attributes
    ----------
    name
        What ``plant.model`` takes.
    origin
        ``"shipped"`` or ``"entry point (DIST)"``.
    model
        The loaded model, or None if it failed to load.
    error
        Why it failed, or "".
    """

    name: str
    origin: str
    model: PlantModel | None
    error: str = ""


def resolve(reference: str) -> PlantModel:
    """The plant model ``reference`` names (cached per reference).

    Raises
    ------
    PlantError
        One line: unknown name, missing file or class, a plugin that raises while it is
        imported, or a declaration :func:`~.plant_model.check_model` refuses.
    """
    if not isinstance(reference, str) or not reference.strip():
        raise PlantError(f"plant.model: expected a plant name, got {reference!r}")
    key = reference.strip()
    cached = _CACHE.get(key) if key in SHIPPED else _CACHE.get(_cache_key(key))
    if cached is not None:
        return cached
    if key in SHIPPED:
        model = SHIPPED[key]
    elif ":" in key:
        model = _instantiate(_load_object(key), key)
        _name(model, key)           # errors name it as written
    else:
        model = _from_entry_point(key)
    check_model(model)
    _CACHE[key if key in SHIPPED else _cache_key(key)] = model
    return model


def _cache_key(reference: str) -> str:
    """A file plugin is cached per file content, so that an edited file is read again."""
    path, _, _ = reference.rpartition(":")
    if path.endswith(".py"):
        try:
            digest = hashlib.sha256(Path(path).read_bytes()).hexdigest()[:16]
        except OSError:
            return reference
        return f"{Path(path).resolve()}:{digest}:{reference}"
    return reference


def _load_object(reference: str) -> object:
    where, _, attr = reference.rpartition(":")
    if not where or not attr.isidentifier():
        raise PlantError(f"plant.model = {reference!r}: expected 'file.py:Class' or "
                         "'module:Class'")
    if where.endswith(".py"):
        path = Path(where)
        if not path.is_file():
            raise PlantError(f"plant.model = {reference!r}: the file {where} does not exist")
        digest = hashlib.sha256(str(path.resolve()).encode()).hexdigest()[:12]
        mod_name = f"clmpc_plant_{path.stem}_{digest}"
        spec = importlib.util.spec_from_file_location(mod_name, path)
        if spec is None or spec.loader is None:
            raise PlantError(f"plant.model = {reference!r}: {where} cannot be imported")
        module = importlib.util.module_from_spec(spec)
        sys.modules[mod_name] = module      # dataclasses and pickling look modules up
        try:
            spec.loader.exec_module(module)
        except Exception as exc:            # the plugin's own fault, in one line
            sys.modules.pop(mod_name, None)
            raise PlantError(f"plant.model = {reference!r}: importing the file raised "
                             f"{type(exc).__name__}: {exc}") from None
    else:
        try:
            module = importlib.import_module(where)
        except Exception as exc:
            raise PlantError(f"plant.model = {reference!r}: importing {where} raised "
                             f"{type(exc).__name__}: {exc}") from None
    try:
        return getattr(module, attr)
    except AttributeError:
        raise PlantError(f"plant.model = {reference!r}: {where} has no {attr}") from None


def _instantiate(obj: object, reference: str) -> PlantModel:
    if isinstance(obj, type) and issubclass(obj, PlantModel):
        try:
            return obj()
        except Exception as exc:
            raise PlantError(f"plant {reference}: {obj.__name__}() raised "
                             f"{type(exc).__name__}: {exc}") from None
    if isinstance(obj, PlantModel):
        return obj
    what = f"the class {obj.__name__}" if isinstance(obj, type) else type(obj).__name__
    raise PlantError(f"plant {reference}: {what} is not a "
                     "clmpc_app.core.plant_model.PlantModel")


def _name(model: PlantModel, reference: str) -> None:
    """Give ``model`` the name it was loaded by (kept if its class does not allow it)."""
    with contextlib.suppress(AttributeError, TypeError):
        object.__setattr__(model, "name", reference)


def _entry_points() -> list[importlib.metadata.EntryPoint]:
    return sorted(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP),
                  key=lambda ep: ep.name)


def _from_entry_point(name: str) -> PlantModel:
    for ep in _entry_points():
        if ep.name == name:
            try:
                obj = ep.load()
            except Exception as exc:
                raise PlantError(f"plant {name}: loading entry point {ep.value} raised "
                                 f"{type(exc).__name__}: {exc}") from None
            model = _instantiate(obj, name)
            _name(model, name)
            return model
    known = sorted(SHIPPED) + [ep.name for ep in _entry_points()]
    raise PlantError(f"plant.model = {name!r} is not a shipped plant, an installed "
                     f"'{ENTRY_POINT_GROUP}' entry point or 'file.py:Class'; known: "
                     f"{', '.join(known)}")


def available() -> list[Available]:
    """The shipped plants and every installed entry point, each loaded (or its error)."""
    out = [Available(name, "shipped", model) for name, model in SHIPPED.items()]
    for ep in _entry_points():
        dist = ep.dist.name if ep.dist is not None else "?"
        try:
            out.append(Available(ep.name, f"entry point ({dist})", resolve(ep.name)))
        except PlantError as exc:
            out.append(Available(ep.name, f"entry point ({dist})", None, str(exc)))
    return out


__all__ = ["DEFAULT_PLANT", "ENTRY_POINT_GROUP", "Available", "available", "resolve"]
