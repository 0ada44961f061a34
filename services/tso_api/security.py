"""The TSO API's writes need ``Authorization: Bearer <token>``, the configured API token."""

from __future__ import annotations

import hmac
from typing import Annotated

from fastapi import Depends, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from windfarm_apc_services.tso_api.settings import SettingsDep

__all__ = ["WRITE_DEPENDENCIES", "require_token"]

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


# the dependencies of every router that writes
WRITE_DEPENDENCIES = [Depends(require_token)]
