"""Signed session and bearer tokens (JWT, HS256) and the key that signs them.

A token names its user by id (``sub``), expires (``exp``) and has a random id of its own
(``jti``), by which signing out revokes it before it expires (`TokenClaims.revocation_id`).
It also carries its user's session epoch (``epoch``, ``users.session_epoch`` when it was
signed): a password reset, a disable or a role change moves the user's epoch on, and every
token signed before is refused from then on.
Browser-session tokens also carry the CSRF token (``csrf``) the page must echo in
``X-CSRF-Token``: the cookie is sent by the browser automatically, the header only by our own
scripts, so a forged cross-site request cannot produce it.
"""

from __future__ import annotations

import hashlib
import os
import secrets
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Literal

import jwt

from roadload_service.settings import Settings

ALGORITHM = "HS256"
"""The only algorithm accepted on decode; pinned so a token cannot choose its own check."""

SECRET_KEY_FILE = "secret_key"
"""File in the data directory holding the generated signing key."""

MAX_TOKEN_ID = 64
"""Longest ``jti`` accepted: the width of ``revoked_tokens.token_id`` (ours are 22 characters)."""

TokenKind = Literal["access", "session"]


class InvalidTokenError(ValueError):
    """A token that is malformed, badly signed, expired or of the wrong kind."""


@dataclass(frozen=True)
class TokenClaims:
    """The checked content of a token.

    Attributes
    ----------
    user_id : int
        The ``sub`` claim.
    kind : {"access", "session"}
        Bearer token (API clients) or browser-session token (cookie).
    csrf : str or None
        The CSRF token bound to a browser session.
    expires_at : datetime.datetime
        The ``exp`` claim, aware UTC.
    token_id : str or None
        The ``jti`` claim; None for tokens signed before tokens carried one.
    epoch : int
        The ``epoch`` claim: the user's session epoch when the token was signed; 0 for tokens
        signed before tokens carried one (the epoch every user started with).
    """

    user_id: int
    kind: TokenKind
    csrf: str | None
    expires_at: datetime
    token_id: str | None = None
    epoch: int = 0

    @property
    def revocation_id(self) -> str | None:
        """The id under which this token is revoked, or None if it cannot be.

        The ``jti``; for a session token without one (signed before tokens had it) the
        SHA-256 of its CSRF claim, which is as random and as unique to the session, so the
        sessions open when this was deployed can be signed out too. Only a bearer token of
        that age has neither (it can only expire).
        """
        if self.token_id is not None:
            return self.token_id
        if self.csrf is not None:
            return hashlib.sha256(self.csrf.encode()).hexdigest()
        return None


def signing_key(settings: Settings) -> str:
    """Return the token signing key: ``settings.secret_key``, else the persisted generated one.

    Parameters
    ----------
    settings : Settings
        Its ``secret_key``, or its data directory, where a generated key is kept.

    Returns
    -------
    str
        The key. A generated key is written once to ``data_dir/secret_key`` with mode 0600, so
        restarts (and several API processes sharing the directory) agree on it.
    """
    if settings.secret_key is not None:
        return settings.secret_key.get_secret_value()
    path = Path(settings.data_dir) / SECRET_KEY_FILE
    try:
        return path.read_text(encoding="ascii").strip()
    except FileNotFoundError:
        pass
    path.parent.mkdir(parents=True, exist_ok=True)
    key = secrets.token_urlsafe(48)
    # Written whole under a name of this process's own, then linked into place: the link fails
    # if another process (API processes starting together) got there first, and a reader never
    # sees a file that exists but is still empty, as it could with O_CREAT | O_EXCL and a write.
    draft = path.with_name(f".{SECRET_KEY_FILE}.{os.getpid()}.{secrets.token_hex(4)}")
    fd = os.open(draft, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    try:
        with os.fdopen(fd, "w", encoding="ascii") as fh:
            fh.write(key)
            fh.flush()
            os.fsync(fh.fileno())
        try:
            os.link(draft, path)
        except FileExistsError:
            return path.read_text(encoding="ascii").strip()
    finally:
        draft.unlink(missing_ok=True)
    return key


def create_token(
    settings: Settings,
    user_id: int,
    *,
    kind: TokenKind = "access",
    lifetime: timedelta | None = None,
    csrf: str | None = None,
    epoch: int = 0,
) -> str:
    """Return a signed token for ``user_id``.

    Parameters
    ----------
    settings : Settings
        Supplies the key and the default lifetime (``access_token_minutes``).
    user_id : int
        Becomes the ``sub`` claim (as a string, as RFC 7519 requires).
    kind : {"access", "session"}, optional
        Bearer token or browser-session token.
    lifetime : datetime.timedelta, optional
        Overrides the default lifetime (a negative one makes an expired token, for tests).
    csrf : str, optional
        CSRF token to bind to a session token.
    epoch : int, optional
        The user's ``session_epoch`` now; the token is valid only while the user's epoch is
        still this one.

    Returns
    -------
    str
        The encoded JWT.
    """
    now = datetime.now(UTC)
    life = lifetime if lifetime is not None else timedelta(minutes=settings.access_token_minutes)
    claims: dict[str, object] = {
        "sub": str(user_id),
        "iat": int(now.timestamp()),
        "exp": int((now + life).timestamp()),
        "kind": kind,
        # 128 random bits: the id a revocation names (`TokenClaims.revocation_id`).
        "jti": secrets.token_urlsafe(16),
        "epoch": epoch,
    }
    if csrf is not None:
        claims["csrf"] = csrf
    return jwt.encode(claims, signing_key(settings), algorithm=ALGORITHM)


def decode_token(settings: Settings, token: str) -> TokenClaims:
    """Check a token's signature, expiry and claims.

    Raises
    ------
    InvalidTokenError
        With a message safe to show the client.
    """
    try:
        claims = jwt.decode(
            token,
            signing_key(settings),
            algorithms=[ALGORITHM],
            options={"require": ["exp", "sub"]},
        )
    except jwt.ExpiredSignatureError as exc:
        raise InvalidTokenError("token expired") from exc
    except jwt.PyJWTError as exc:
        raise InvalidTokenError("invalid token") from exc
    kind = claims.get("kind")
    sub = claims.get("sub")
    if kind not in ("access", "session") or not isinstance(sub, str) or not sub.isdigit():
        raise InvalidTokenError("invalid token")
    csrf = claims.get("csrf")
    jti = claims.get("jti")
    if jti is not None and (not isinstance(jti, str) or not 0 < len(jti) <= MAX_TOKEN_ID):
        raise InvalidTokenError("invalid token")
    epoch = claims.get("epoch", 0)
    # bool is an int in Python; a signed token of ours never holds one here.
    if not isinstance(epoch, int) or isinstance(epoch, bool) or epoch < 0:
        raise InvalidTokenError("invalid token")
    return TokenClaims(
        user_id=int(sub),
        kind=kind,
        csrf=csrf if isinstance(csrf, str) else None,
        expires_at=datetime.fromtimestamp(int(claims["exp"]), UTC),
        token_id=jti,
        epoch=epoch,
    )


def new_csrf_token() -> str:
    """Return a random CSRF token."""
    return secrets.token_urlsafe(32)
