"""The TSO API's writes need ``Authorization: Bearer <token>``, the configured API token; with a
read token configured, the reads need it or the write token (``middleware.ReadTokenCheck``)."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from fastapi.security.utils import get_authorization_scheme_param
from pydantic import SecretStr

from windfarm_apc_services.tso_api.settings import SettingsDep, TsoApiSettings

__all__ = ["WRITE_DEPENDENCIES", "read_allowed", "require_token"]

_bearer = HTTPBearer(auto_error=False, description="the API token (WINDFARM_APC_API_TOKEN)")


def require_token(
    request: Request,
    settings: SettingsDep,
    credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)],
) -> None:
    """401 unless the request carries the configured bearer token (constant-time compare)."""
    expected = settings.api_token.get_secret_value() if settings.api_token is not None else ""
    given = credentials.credentials if credentials is not None else ""
    if expected and hmac.compare_digest(given.encode("utf-8"), expected.encode("utf-8")):
        return
    request.app.state.metrics.count_auth_failure()
    detail = (
        "writes are disabled: the server has no API token (set WINDFARM_APC_API_TOKEN)"
        if not expected
        else "missing or wrong bearer token"
    )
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
