"""Key files (make, load, the errors a user sees) and the signing state file beside them."""

from __future__ import annotations

import hashlib
import os
import stat

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from droneswarm.errors import DroneswarmError
from droneswarm.mavlink.keys import KeyFileError, load_key_file, new_key_file
from droneswarm.mavlink.signing import SigningConfig, SigningKeyError
from droneswarm.mavlink.signing_state import (
    SigningState,
    SigningStateError,
    load_state,
    save_state,
    state_path_for,
)


def test_new_key_file_is_private_random_and_loads_back(tmp_path) -> None:  # type: ignore[no-untyped-def]
    old = os.umask(0o022)  # a usual umask must not widen the file
    try:
        kf = new_key_file(tmp_path / "fleet.key")
    finally:
        os.umask(old)
    assert stat.S_IMODE(kf.path.stat().st_mode) == 0o600
    assert len(kf.passphrase) == 64 and bytes.fromhex(kf.passphrase)
    assert kf.key == hashlib.sha256(kf.passphrase.encode()).digest()  # as MAVProxy derives it
    assert kf.mavproxy_setup == f"signing setup {kf.passphrase}"
    assert bytes.fromhex(kf.key_hex) == kf.key and len(kf.key) == 32
    again = load_key_file(kf.path)
    assert again.key == kf.key
    other = new_key_file(tmp_path / "other.key")
    assert other.key != kf.key
    cfg = again.signing_config()
    assert cfg.key == kf.key and cfg.state_path == state_path_for(kf.path)


def test_new_key_file_does_not_replace_one(tmp_path) -> None:  # type: ignore[no-untyped-def]
    kf = new_key_file(tmp_path / "k")
    with pytest.raises(KeyFileError, match="already there"):
        new_key_file(tmp_path / "k")
    assert load_key_file(tmp_path / "k").key == kf.key
    assert new_key_file(tmp_path / "k", overwrite=True).key != kf.key


def test_missing_key_file(tmp_path) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(KeyFileError, match="no such key file"):
        load_key_file(tmp_path / "nope.key")


@pytest.mark.parametrize(
    ("content", "match"),
    [(b"", "got 0 bytes"), (b"ab" * 16, "got 32 bytes"), (b"zz" * 32, "not 64 hex"),
     (bytes(range(128, 160)), "got 32 bytes"), (b"a" * 65, "got 65 bytes")],
    ids=["empty", "short-hex", "not-hex", "raw-bytes", "long"],
)  # fmt: skip
def test_malformed_key_file(tmp_path, content: bytes, match: str) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "bad.key"
    p.write_bytes(content)
    p.chmod(0o600)
    with pytest.raises(KeyFileError, match=match) as err:
        load_key_file(p)
    assert str(p) in str(err.value) and isinstance(err.value, DroneswarmError)


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o666])
def test_key_file_readable_by_others_is_refused(tmp_path, mode: int) -> None:  # type: ignore[no-untyped-def]
    kf = new_key_file(tmp_path / "k")
    kf.path.chmod(mode)
    with pytest.raises(KeyFileError, match=f"mode {mode:04o}.*chmod 600"):
        load_key_file(kf.path)


def test_signing_config_checks_its_values() -> None:
    with pytest.raises(SigningKeyError, match="32 bytes"):
        SigningConfig(b"short")
    with pytest.raises(SigningKeyError, match="link_id"):
        SigningConfig(bytes(32), link_id=256)
    with pytest.raises(SigningKeyError, match="max_ahead_s"):
        SigningConfig(bytes(32), max_ahead_s=0)


streams = st.dictionaries(
    st.tuples(st.integers(0, 255), st.integers(0, 255), st.integers(0, 255)),
    st.integers(0, 2**48 - 1),
    max_size=8,
)


@settings(derandomize=True, max_examples=60, deadline=None)
@given(a=streams, b=streams, ta=st.integers(0, 2**48), tb=st.integers(0, 2**48))
def test_state_saves_merge_newest_wins(tmp_path_factory, a, b, ta, tb) -> None:  # type: ignore[no-untyped-def]
    path = tmp_path_factory.mktemp("state") / "k.state.json"
    save_state(path, SigningState(dict(a), ta))
    merged = save_state(path, SigningState(dict(b), tb))  # another link, same key
    back = load_state(path)
    assert back == merged
    assert back.tx_timestamp == max(ta, tb)
    for key in a.keys() | b.keys():
        assert back.streams[key] == max(a.get(key, -1), b.get(key, -1))
    assert stat.S_IMODE(path.stat().st_mode) == 0o600


@pytest.mark.parametrize(
    "text", ["{", "[]", '{"format": "x"}', '{"format": "droneswarm-signing-state", "version": 9}',
             '{"format": "droneswarm-signing-state", "version": 1, "streams": [[1, 2]]}'],
)  # fmt: skip
def test_corrupt_state_file_is_a_clear_error(tmp_path, text: str) -> None:  # type: ignore[no-untyped-def]
    p = tmp_path / "k.state.json"
    p.write_text(text)
    with pytest.raises(SigningStateError, match="not a signing state file.*delete it"):
        load_state(p)


def test_missing_state_file_is_empty(tmp_path) -> None:  # type: ignore[no-untyped-def]
    assert load_state(tmp_path / "none.json") == SigningState()
