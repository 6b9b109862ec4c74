"""Password hashing (argon2id) and API key generation.

Passwords are low-entropy, so they get a slow, salted, memory-hard hash. API keys are 256-bit
random tokens: brute force is hopeless, so a plain SHA-256 suffices, and it is fast enough to
check on every request and deterministic, so the database can look a key up by its hash.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError

API_KEY_PREFIX = "rl_"
"""Every key starts with it, so leaked keys are recognisable by secret scanners."""

_DISPLAY_CHARS = 8
# argon2-cffi's defaults follow RFC 9106's second recommended profile (argon2id, 64 MiB).
_hasher = PasswordHasher()


def hash_password(password: str) -> str:
    """Return the argon2id hash of ``password`` (salt and parameters included).

    Raises
    ------
    ValueError
        If the password is empty.
    """
    if not password:
        raise ValueError("password must not be empty")
    return _hasher.hash(password)


def verify_password(password_hash: str, password: str) -> bool:
    """Return whether ``password`` matches ``password_hash``.

    A malformed stored hash reads as a mismatch rather than an error, so a corrupt row locks
    one account instead of failing the sign-in endpoint.
    """
    try:
        return _hasher.verify(password_hash, password)
    except (VerificationError, InvalidHashError):
        return False


def password_needs_rehash(password_hash: str) -> bool:
    """Return whether the hash used weaker parameters than today's (rehash after sign-in)."""
    try:
        return _hasher.check_needs_rehash(password_hash)
    except InvalidHashError:
        return True


@dataclass(frozen=True)
class NewApiKey:
    """A freshly generated key: `plaintext` is shown once, the rest is stored.

    Attributes
    ----------
    plaintext : str
        The key the client sends; never stored.
    prefix : str
        The first characters of the key, stored to let a user tell their keys apart.
    key_hash : str
        SHA-256 hex digest of `plaintext`, stored and looked up.
    """

    plaintext: str
    prefix: str
    key_hash: str


def hash_api_key(plaintext: str) -> str:
    """Return the stored form of an API key (SHA-256, hex)."""
    return hashlib.sha256(plaintext.encode("utf-8")).hexdigest()


def generate_api_key() -> NewApiKey:
    """Generate a random API key (32 bytes of entropy).

    Returns
    -------
    NewApiKey
        Its plaintext (to show once), display prefix and hash.
    """
    plaintext = API_KEY_PREFIX + secrets.token_urlsafe(32)
    return NewApiKey(
        plaintext=plaintext,
        prefix=plaintext[: len(API_KEY_PREFIX) + _DISPLAY_CHARS],
        key_hash=hash_api_key(plaintext),
    )


def api_key_matches(plaintext: str, key_hash: str) -> bool:
    """Return whether ``plaintext`` hashes to ``key_hash`` (constant-time comparison)."""
    return secrets.compare_digest(hash_api_key(plaintext), key_hash)


def generate_password() -> str:
    """Return a random password for the bootstrap admin (about 128 bits)."""
    return secrets.token_urlsafe(16)
