"""JSON records read through typed models: a file that does not match names itself and the
field (``scene_camera.json: fx: Input should be a valid number``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from kgdata.config import validation_message
from kgdata.errors import InputError

Record = TypeVar("Record", bound=BaseModel)


def read_json(path: Path) -> Any:
    """The parsed JSON of ``path``.

    Raises
    ------
    InputError
        The file is missing, unreadable or not JSON.
    """
    path = Path(path)
    try:
        return json.loads(path.read_text("utf-8"))
    except FileNotFoundError:
        raise InputError(path, "missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(path, f"cannot be read ({exc})") from None


def validated(path: Path, model: type[Record], data: Any) -> Record:
    """``data`` (parsed from ``path``) as ``model``.

    Raises
    ------
    InputError
        Naming ``path`` and the first field that does not match (``instances.0.sRT: ...``).
    """
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise InputError(Path(path), validation_message(exc)) from None
