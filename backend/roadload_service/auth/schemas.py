"""Request and response bodies of the auth and admin endpoints (allow-lists of fields)."""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from roadload_service.api.text import NulFreeModel
from roadload_service.auth.models import KeyScope, Role


class UserOut(BaseModel):
    """A user as the API shows it: never the password hash."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    username: str
    role: Role
    disabled: bool
    created_at: datetime


class MeOut(UserOut):
    """The signed-in user and how the request authenticated."""

    scope: Literal["read", "write", "admin"]
    via: Literal["token", "api_key", "cookie"]


class TokenOut(BaseModel):
    """An OAuth2 bearer token."""

    access_token: str
    token_type: Literal["bearer"] = "bearer"
    expires_in: int = Field(description="Seconds until the token expires.")


class SignIn(NulFreeModel):
    """Browser sign-in credentials (JSON form of the ``/auth/session`` body)."""

    nul_allowed = frozenset({"password"})

    username: str = Field(min_length=1, max_length=64)
    password: str = Field(min_length=1, max_length=1024)


class SessionOut(BaseModel):
    """A started browser session: the cookie is set; send `csrf_token` as ``X-CSRF-Token``."""

    csrf_token: str
    expires_at: datetime
    user: UserOut


class UserCreate(NulFreeModel):
    """A new user."""

    nul_allowed = frozenset({"password"})

    model_config = ConfigDict(extra="forbid")

    username: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")
    password: str = Field(min_length=8, max_length=1024)
    role: Role = Role.VIEWER


class UserPatch(NulFreeModel):
    """Changes to a user; omitted fields stay as they are."""

    nul_allowed = frozenset({"password"})

    model_config = ConfigDict(extra="forbid")

    role: Role | None = None
    disabled: bool | None = None
    password: str | None = Field(default=None, min_length=8, max_length=1024)


class ApiKeyCreate(NulFreeModel):
    """A key to issue; `owner_id` (admins only) issues it for another user."""

    model_config = ConfigDict(extra="forbid")

    name: str = Field(min_length=1, max_length=128)
    scope: KeyScope = KeyScope.READ
    expires_at: datetime | None = Field(default=None, description="Aware timestamp, future.")
    owner_id: int | None = None


class ApiKeyOut(BaseModel):
    """A key as listed: its display prefix, never the secret or its hash."""

    model_config = ConfigDict(from_attributes=True)

    id: int
    owner_id: int
    name: str
    prefix: str
    scope: KeyScope
    created_at: datetime
    expires_at: datetime | None
    revoked_at: datetime | None
    last_used_at: datetime | None


class ApiKeyCreated(ApiKeyOut):
    """A just-issued key; `key` is shown this once and cannot be retrieved later."""

    key: str


class UserList(BaseModel):
    """A page of users."""

    items: list[UserOut]
    total: int
    limit: int
    offset: int


class ApiKeyList(BaseModel):
    """A page of API keys."""

    items: list[ApiKeyOut]
    total: int
    limit: int
    offset: int
