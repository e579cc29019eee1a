"""Configs' machinery: the strict base model, the type checker that refuses what
pydantic would coerce (``frames = true`` is not 1), and one message per bad key."""

from __future__ import annotations

import types
from typing import Any, TypeVar, Union, get_args, get_origin

from pydantic import BaseModel, ConfigDict, ValidationError

from kgdata.errors import ConfigError


class StageConfig(BaseModel):
    """Base of all stage configs: strict about unknown keys, immutable once built."""

    model_config = ConfigDict(extra="forbid", frozen=True)


Config = TypeVar("Config", bound=BaseModel)


def validation_message(exc: ValidationError, where: str = "") -> str:
    """``key.path: reason`` of the first error, prefixed by ``where`` (a recipe table)."""
    error = exc.errors()[0]
    key = ".".join(str(p) for p in (where, *error["loc"]) if p != "") or "options"
    return f"{key}: {error['msg']}"


def _type_problem(annotation: Any, value: Any) -> str | None:
    """Why ``value`` is not strictly of ``annotation`` (bool, int, float, str, their tuples and
    lists, optionals), or ``None``; other annotations are left to pydantic."""
    origin, args = get_origin(annotation), get_args(annotation)
    if origin is Union or origin is types.UnionType:
        if value is None and type(None) in args:
            return None
        problems = [_type_problem(a, value) for a in args if a is not type(None)]
        return None if any(p is None for p in problems) else problems[0]
    if annotation is bool:
        return None if isinstance(value, bool) else f"{value!r} is not true or false"
    if annotation is int:
        return None if isinstance(value, int) and not isinstance(value, bool) else \
            f"{value!r} is not an integer"
    if annotation is float:
        return None if isinstance(value, int | float) and not isinstance(value, bool) else \
            f"{value!r} is not a number"
    if annotation is str:
        return None if isinstance(value, str) else f"{value!r} is not a string"
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            return f"{value!r} is not a list"
        if origin is list or (len(args) == 2 and args[1] is Ellipsis):
            items = [args[0] if args else Any] * len(value)
        else:
            items = list(args) + [Any] * max(0, len(value) - len(args))
        for item, annotation_i in zip(value, items, strict=False):
            problem = _type_problem(annotation_i, item)
            if problem is not None:
                return problem
    return None


def strict_types(model: type[BaseModel], values: dict, where: str = "") -> None:
    """Refuse values that pydantic would coerce: ``true`` for a number, ``"8"`` for 8, ``1`` for
    a switch. Nested tables (``[render.plane]``) are checked against their models.

    Raises
    ------
    ConfigError
        Naming ``where.key`` and the value.
    """
    for key, value in values.items():
        field = model.model_fields.get(key)
        if field is None or value is None:
            continue  # unknown keys: pydantic names them
        name = f"{where}.{key}" if where else key
        annotation = field.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            if isinstance(value, dict):
                strict_types(annotation, value, name)
            continue
        problem = _type_problem(annotation, value)
        if problem is not None:
            raise ConfigError(f"{name}: {problem}")


def build_config(model: type[Config], values: dict, where: str = "") -> Config:
    """``model(**values)``; a validation error becomes a :class:`ConfigError` naming the key.

    ``None`` values are left out, so that options not given keep the model's defaults. Types
    are strict (:func:`strict_types`): a recipe's ``frames = true`` is an error, not 1.
    """
    values = {k: v for k, v in values.items() if v is not None}
    strict_types(model, values, where)
    try:
        return model(**values)
    except ValidationError as exc:
        raise ConfigError(validation_message(exc, where)) from None
