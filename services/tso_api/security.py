"""The TSO API's writes need ``Authorization: Bearer <token>``, the configured API token; with a
read token configured, the reads need it or the write token (``middleware.TokenCheck``, which also checks the write token before a request takes a slot)."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.security.utils import get_authorization_scheme_param
from pydantic import SecretStr

from windfarm_apc_services.tso_api.settings import SettingsDep, TsoApiSettings

__all__ = ["WRITE_DEPENDENCIES", "read_allowed", "require_token", "write_refusal"]

_bearer = HTTPBearer(auto_error=False, description="the API token (WINDFARM_APC_API_TOKEN)")


def _write_refusal(settings: TsoApiSettings, given: str) -> str | None:
    """Why a write with bearer token ``given`` is refused (None: it is the API token)."""
    expected = settings.api_token.get_secret_value() if settings.api_token is not None else ""
    if expected and hmac.compare_digest(given.encode("utf-8"), expected.encode("utf-8")):
        return None
    if not expected:
        return "writes are disabled: the server has no API token (set WINDFARM_APC_API_TOKEN)"
    return "missing or wrong bearer token"


def write_refusal(settings: TsoApiSettings, authorization: str | None) -> str | None:
    """Why a write with this Authorization header is refused (None: it may write); for the
    middleware, which judges it before the request takes a slot."""
    scheme, given = get_authorization_scheme_param(authorization)
    return _write_refusal(settings, given if scheme.lower() == "bearer" else "")


def require_token(
    request: Request,
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 unless the request carries the configured bearer token (constant-time compare)."""
    detail = _write_refusal(settings, credentials.credentials if credentials is not None else "")
    if detail is None:
        return
    request.app.state.metrics.count_auth_failure()
    raise HTTPException(
        status.HTTP_401_UNAUTHORIZED, detail=detail, headers={"WWW-Authenticate": "Bearer"}
    )


def _matches(given: str, expected: SecretStr | None) -> bool:
    """Whether ``given`` is the configured token (constant-time compare; none: never)."""
    if expected is None or not expected.get_secret_value():
        return False
    return hmac.compare_digest(given.encode("utf-8"), expected.get_secret_value().encode("utf-8"))


def read_allowed(settings: TsoApiSettings, authorization: str | None) -> bool:
    """Whether a read with this Authorization header is answered: always without a read token
    configured, else with ``Bearer <read token>`` or ``Bearer <write token>``."""
    if settings.api_read_token is None:
        return True
    scheme, given = get_authorization_scheme_param(authorization)
    if scheme.lower() != "bearer" or not given:
        return False
    # both compared, whichever matches: the time taken does not tell which token it was
    as_reader = _matches(given, settings.api_read_token)
    as_writer = _matches(given, settings.api_token)
    return as_reader or as_writer


# the dependencies of every router that writes
WRITE_DEPENDENCIES = [Depends(require_token)]
