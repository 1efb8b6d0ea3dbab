"""vggtface.identity: file hashes memoised without serving an edited file's old hash."""

from __future__ import annotations

import hashlib
import os
import time

import pytest

from vggtface import identity


@pytest.fixture
def memo(tmp_path, monkeypatch):
    """A fresh user cache, every hash settled (remembered across processes at once)."""
    monkeypatch.setenv("VGGTFACE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(identity, "_PERSISTED", None)
    monkeypatch.setattr(identity, "_SHA_CACHE", {})
    monkeypatch.setattr(identity, "SETTLE_SECONDS", -1.0)
    return identity


def test_a_file_rewritten_with_its_size_and_mtime_restored_is_hashed_again(memo, tmp_path, monkeypatch):
    path = tmp_path / "photo.bmp"
    path.write_bytes(b"A" * 1000)
    first = memo.file_sha256(path)
    memo.files_identity([path])  # saves the memo to the user cache
    st = os.stat(path)
    time.sleep(0.02)
    path.write_bytes(b"B" * 1000)  # in place: the same size ...
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))  # ... and the same mtime
    assert os.stat(path).st_mtime_ns == st.st_mtime_ns and os.stat(path).st_size == st.st_size
    assert memo.file_sha256(path) == hashlib.sha256(b"B" * 1000).hexdigest() != first
    monkeypatch.setattr(memo, "_SHA_CACHE", {})
    monkeypatch.setattr(memo, "_PERSISTED", None)  # a new process: only the user cache's memo
    assert memo.file_sha256(path) == hashlib.sha256(b"B" * 1000).hexdigest()


def test_the_memo_serves_an_unchanged_file_without_reading_it(memo, tmp_path, monkeypatch):
    path = tmp_path / "weights.bin"
    path.write_bytes(b"w" * 4096)
    digest = memo.file_sha256(path)
    memo.files_identity([path])
    assert memo.memo_key(path, os.stat(path)) in memo._memo()
    monkeypatch.setattr(memo, "_SHA_CACHE", {})
    monkeypatch.setattr(memo, "_PERSISTED", None)  # a new process

    def refuse(*args, **kwargs):
        raise AssertionError("the file was read although the memo knows it")

    monkeypatch.setattr("builtins.open", refuse)
    assert memo.file_sha256(path) == digest
