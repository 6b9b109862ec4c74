"""Text a client sends may not contain NUL (U+0000): one rule for every way text comes in.

PostgreSQL's text columns cannot hold NUL (the driver refuses the value with a DataError),
while SQLite stores it as sent. So the same request would be a 422 on one backend and stored on
the other. Refusing NUL before anything is stored, here, gives both backends one answer: a 422
whose detail names the field, in the shape of every other validation problem
(``"body.name: text must not contain NUL (U+0000)"``).

The pieces, all built on `find_nul`:

- `NulFreeModel`, the base of request bodies: checks every field, nested objects and lists
  included (a dataset, a channel map), and the members an ``extra="allow"`` model keeps;
- `NulFreeStr`, a string type for query and form parameters declared one by one;
- `require_nul_free`, for text a view parses itself (a JSON import read from the raw body).

Text read from uploaded files (CSV headers, MDF4 channel names) is checked by the upload
parsers, which name the channel or the row instead of a field.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Annotated, Any, ClassVar

from pydantic import (
    AfterValidator,
    BaseModel,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from roadload_service.api.errors import validation_problem_error

NUL = "\x00"
"""The character refused."""

NUL_MESSAGE = "text must not contain NUL (U+0000)"
"""The message of every refusal; a location is put in front of it."""

NUL_ERROR_TYPE = "string_nul"
"""The ``type`` of the validation error, next to pydantic's own (``string_too_long``, ...)."""


def _label(key: object) -> str:
    # A key that itself holds the NUL is shown escaped: the detail stays printable text.
    return str(key).replace(NUL, "\\u0000")


def _walk(value: Any, path: tuple[str, ...]) -> Iterator[tuple[str, ...]]:
    if isinstance(value, str):
        if NUL in value:
            yield path
    elif isinstance(value, Mapping):
        for key, item in value.items():
            where = (*path, _label(key))
            if isinstance(key, str) and NUL in key:
                yield where
            else:
                yield from _walk(item, where)
    elif isinstance(value, list | tuple | set | frozenset):
        for index, item in enumerate(value):
            yield from _walk(item, (*path, str(index)))


def find_nul(value: Any) -> tuple[str, ...] | None:
    """Return where the first NUL in ``value`` is, or None when there is none.

    Parameters
    ----------
    value : Any
        A string, or JSON-like data (mappings, lists, tuples, sets) of any depth; other
        values (numbers, dates, None) hold no text and are skipped.

    Returns
    -------
    tuple of str or None
        The path to the string (or mapping key) holding a NUL: ``()`` for ``value`` itself,
        ``("road_types", "city", "note")`` for a nested member, list indices as digits.
    """
    return next(_walk(value, ()), None)


def _nul_error(path: tuple[str, ...]) -> PydanticCustomError:
    # A PydanticCustomError, not a ValueError: pydantic would prefix "Value error, ".
    where = ".".join(path)
    message = f"{NUL_MESSAGE} (at {where})" if where else NUL_MESSAGE
    return PydanticCustomError(NUL_ERROR_TYPE, message)


def reject_nul(value: Any) -> Any:
    """Return ``value`` unchanged if it holds no NUL; usable as a pydantic after-validator.

    Raises
    ------
    pydantic_core.PydanticCustomError
        Of type ``string_nul``; its message names the nested member holding the NUL, as
        ``(at road_types.city)`` (the field itself is named by the error's location).
    """
    path = find_nul(value)
    if path is not None:
        raise _nul_error(path)
    return value


NulFreeStr = Annotated[str, AfterValidator(reject_nul)]
"""A string without NUL, e.g. ``Annotated[NulFreeStr, Query(max_length=64)]``."""


class NulFreeModel(BaseModel):
    """Base of request bodies: no field, however nested, may hold a NUL.

    One validator for every field (``"*"``) instead of a type on each: a field added later is
    covered without anyone remembering to. It runs after the field's own type checks, so a
    wrong type still gets pydantic's message.
    """

    nul_allowed: ClassVar[frozenset[str]] = frozenset()
    """Fields exempt from the rule: a password is hashed and never stored as text, and
    refusing a NUL in it would only lock out whoever chose one."""

    @field_validator("*", mode="after")
    @classmethod
    def _no_nul(cls, value: Any, info: ValidationInfo) -> Any:
        if info.field_name in cls.nul_allowed:
            return value
        return reject_nul(value)

    @model_validator(mode="after")
    def _no_nul_in_extra(self) -> NulFreeModel:
        # Members an extra="allow" model keeps are not fields: field validators skip them.
        # Their name is part of the message, as no field location can carry it.
        path = find_nul(self.model_extra or {})
        if path is not None:
            raise _nul_error(path)
        return self


def require_nul_free(value: Any, where: str) -> None:
    """Refuse (422) text holding a NUL that a view parsed itself, e.g. a raw JSON body.

    Parameters
    ----------
    value : Any
        The parsed data (as for `find_nul`).
    where : str
        Location of ``value`` in the request, e.g. ``"body"``; the detail reads
        ``"body.source: text must not contain NUL (U+0000)"``.

    Raises
    ------
    roadload_service.api.errors.ProblemError
        422 with the same ``errors`` member as a failed validation.
    """
    path = find_nul(value)
    if path is not None:
        loc = ".".join((where, *path)) if where else ".".join(path)
        raise validation_problem_error([{"loc": loc, "msg": NUL_MESSAGE, "type": NUL_ERROR_TYPE}])
