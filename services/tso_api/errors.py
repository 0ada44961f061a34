"""The TSO API's 422: every bad input answers a ``message`` that names the field."""

from __future__ import annotations

from typing import Any

from fastapi import Request, status
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse

__all__ = ["invalid", "validation_error"]


def invalid(field: str, message: str, value: Any) -> RequestValidationError:
    """A 422 naming ``field`` (a dotted body path), like pydantic's own."""
    return RequestValidationError(
        [
            {
                "type": "value_error",
                "loc": ("body", *field.split(".")),
                "msg": message,
                "input": value,
            }
        ]
    )


def _field_name(loc: tuple | list) -> str:
    parts = [str(p) for p in loc if p != "body"]
    return ".".join(parts) or "body"


async def validation_error(request: Request, error: RequestValidationError) -> JSONResponse:
    """The app's handler of ``RequestValidationError``: counted, and one message naming every
    field."""
    request.app.state.metrics.count_validation_failure()
    details = []
    for item in error.errors():
        loc = item.get("loc", ())
        msg = str(item.get("msg", "invalid"))
        kind = item.get("type", "value_error")
        if kind == "json_invalid":  # loc is ("body", character position)
            field, msg = "body", f"{msg} at character {loc[-1] if len(loc) > 1 else '?'}"
        else:
            field = _field_name(loc)
        details.append({"field": field, "loc": list(loc), "msg": msg, "type": kind})
    message = "; ".join(f"{d['field']}: {d['msg']}" for d in details)
    return JSONResponse(
        {"message": message, "detail": details}, status_code=status.HTTP_422_UNPROCESSABLE_CONTENT
    )
