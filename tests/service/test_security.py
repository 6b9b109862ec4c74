from __future__ import annotations

from argon2 import PasswordHasher

from roadload_service.security import (
    API_KEY_PREFIX,
    api_key_matches,
    generate_api_key,
    generate_password,
    hash_api_key,
    hash_password,
    password_needs_rehash,
    verify_password,
)


def test_password_hash_verifies_and_is_salted() -> None:
    first, second = hash_password("correct horse"), hash_password("correct horse")
    assert first.startswith("$argon2id$") and first != second
    assert verify_password(first, "correct horse")
    assert not verify_password(first, "correct horse!")
    assert not verify_password("not a hash", "correct horse")
    assert not password_needs_rehash(first)


def test_weak_parameters_need_rehash() -> None:
    weak = PasswordHasher(time_cost=1, memory_cost=8, parallelism=1).hash("pw")
    assert verify_password(weak, "pw")
    assert password_needs_rehash(weak)
    assert password_needs_rehash("garbage")


def test_api_keys_are_random_and_stored_as_hash() -> None:
    key, other = generate_api_key(), generate_api_key()
    assert key.plaintext != other.plaintext
    assert key.plaintext.startswith(API_KEY_PREFIX) and len(key.plaintext) > 40
    assert key.plaintext.startswith(key.prefix) and len(key.prefix) == len(API_KEY_PREFIX) + 8
    assert key.key_hash == hash_api_key(key.plaintext) and len(key.key_hash) == 64
    assert key.plaintext not in key.key_hash
    assert api_key_matches(key.plaintext, key.key_hash)
    assert not api_key_matches(other.plaintext, key.key_hash)


def test_generated_passwords_differ() -> None:
    assert len({generate_password() for _ in range(10)}) == 10
