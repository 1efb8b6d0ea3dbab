"""Model files on first use (vggtface.downloads) against a local HTTP server the tests start:
truncated and resumed transfers, a server that ignores Range, checksums pinned and recorded,
an error page, offline refusal, gdown's path, and the hub file's place in huggingface_hub's cache."""

from __future__ import annotations

import hashlib
import importlib.util
import os
from pathlib import Path

import pytest

from vggtface import downloads as D
from vggtface.errors import UserError
from vggtface.plugin import WeightFile

from tests.download_server import ModelServer

PAYLOAD = os.urandom(1 << 21)  # 2 MiB
SHA = hashlib.sha256(PAYLOAD).hexdigest()


@pytest.fixture(autouse=True)
def _private_caches(tmp_path, monkeypatch):
    monkeypatch.setenv("VGGTFACE_CACHE", str(tmp_path / "cache"))
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    for var in ("VGGTFACE_OFFLINE", "HF_HUB_OFFLINE", "VGGTFACE_MODELS_URL_TEST_MODEL"):
        monkeypatch.delenv(var, raising=False)


@pytest.fixture
def server():
    with ModelServer(PAYLOAD) as srv:
        yield srv


def _file(tmp_path: Path, url: str, **kw) -> WeightFile:
    return WeightFile(
        name="test-model",
        group="test",
        purpose="test network",
        licence="none",
        path=tmp_path / "models" / "model.bin",
        url=url,
        size=len(PAYLOAD),
        **kw,
    )


def test_a_truncated_transfer_is_kept_as_part_and_never_passes_for_the_file(tmp_path, server):
    wf = _file(tmp_path, server.url())
    server.cut_after = 700_000
    with pytest.raises(
        UserError, match=r"stopped after 700000 of 2097152 bytes; the partial file .*model\.bin\.part is kept"
    ):
        D.download(wf)
    assert not wf.path.exists()
    assert wf.path.with_name("model.bin.part").stat().st_size == 700_000
    state = D.check(wf)
    assert state.status == "partial" and state.size == 700_000 and not state.usable
    assert D.read_record(wf.path) is None


def test_a_resumed_transfer_asks_for_the_rest_and_gives_the_right_bytes(tmp_path, server):
    wf = _file(tmp_path, server.url())
    server.cut_after = 700_000
    with pytest.raises(UserError):
        D.download(wf)
    server.cut_after, server.sent = None, 0
    lines: list[str] = []
    assert D.download(wf, echo=lines.append) == wf.path
    assert server.requests[-1] == ("/model.bin", "bytes=700000-")
    assert server.sent == len(PAYLOAD) - 700_000  # only the rest came over the wire
    assert wf.path.read_bytes() == PAYLOAD and not wf.path.with_name("model.bin.part").exists()
    assert D.read_record(wf.path)["sha256"] == SHA
    assert D.check(wf).status == "recorded" and D.check(wf, verify=True).status == "checksum ok"
    assert lines == [f"Downloading the test network file model.bin (about 2.1 MB) from {server.url()} to {wf.path}"]


def test_a_server_that_ignores_range_sends_everything_again(tmp_path, server):
    wf = _file(tmp_path, server.url())
    part = wf.path.with_name("model.bin.part")
    part.parent.mkdir(parents=True)
    part.write_bytes(b"x" * 1000)  # not even the file's first bytes: must not survive
    server.honour_range = False
    D.download(wf)
    assert server.requests[-1][1] == "bytes=1000-" and wf.path.read_bytes() == PAYLOAD


def test_a_pinned_checksum_mismatch_is_refused_and_nothing_kept(tmp_path, server):
    wf = _file(tmp_path, server.url(), sha256="0" * 64)
    with pytest.raises(UserError, match=r"has sha256 [0-9a-f]{12}\.\.\., expected 000000000000\.\.\..*it was not kept"):
        D.download(wf)
    assert not wf.path.exists() and not wf.path.with_name("model.bin.part").exists()
    ok = _file(tmp_path, server.url(), sha256=SHA)
    assert D.download(ok).read_bytes() == PAYLOAD


def test_the_recorded_checksum_catches_a_later_corruption(tmp_path, server):
    wf = _file(tmp_path, server.url())
    D.download(wf)
    data = bytearray(wf.path.read_bytes())
    data[12345] ^= 0xFF  # same size, one byte flipped
    wf.path.write_bytes(bytes(data))
    state = D.check(wf)
    assert state.status == "checksum mismatch" and state.expected_sha256 == SHA
    planned = D.plan([wf])
    assert not planned.fetch and len(planned.problems) == 1
    assert planned.problems[0].startswith(
        f"The test network file {wf.path} does not match the sha256 recorded at its first download"
    )
    assert "delete it and run `vggtface models download test`" in planned.problems[0]
    with pytest.raises(UserError, match="does not match the sha256 recorded"):
        D.download(wf)  # a run never replaces it silently
    D.download(wf, replace=True)  # `vggtface models download` fetches it again
    assert wf.path.read_bytes() == PAYLOAD and D.check(wf, verify=True).status == "checksum ok"


def test_a_file_put_in_place_by_hand_is_recorded_at_first_use(tmp_path):
    wf = _file(tmp_path, "http://127.0.0.1:9/never-asked")
    wf.path.parent.mkdir(parents=True)
    wf.path.write_bytes(PAYLOAD)
    assert D.check(wf).status == "present"
    assert D.plan([wf]).problems == [] and D.plan([wf]).fetch == []
    assert D.read_record(wf.path)["sha256"] == SHA and D.check(wf).status == "recorded"


def test_an_error_page_is_not_a_checkpoint(tmp_path):
    with ModelServer(b"<html>quota exceeded</html>") as srv:
        wf = _file(tmp_path, srv.url())  # declared about 2 MB
        with pytest.raises(
            UserError, match=r"gave 27 bytes where about 2.1 MB were expected \(an error page\?\); nothing was kept"
        ):
            D.download(wf)
    assert not wf.path.exists() and not wf.path.with_name("model.bin.part").exists()


def test_offline_refuses_with_the_manual_command_and_the_path(tmp_path, server, monkeypatch):
    wf = _file(tmp_path, server.url(), local_param="geometry.weights")
    monkeypatch.setenv("VGGTFACE_OFFLINE", "1")
    with pytest.raises(UserError) as err:
        D.download(wf)
    msg = str(err.value)
    assert (
        server.requests == [] and "\n" not in msg and msg.count(". ") == 0
    )  # one sentence, nothing asked of the server
    assert f"is not at {wf.path} and cannot be downloaded (offline mode is on" in msg
    assert f"`curl -L -o model.bin {server.url()}`" in msg and msg.endswith(
        f"put it at {wf.path}, or set geometry.weights=/path/to/model.bin."
    )
    planned = D.plan(
        [
            wf,
            WeightFile(
                name="opt",
                group="test",
                purpose="optional",
                licence="",
                path=tmp_path / "o.bin",
                url=server.url(),
                optional=True,
            ),
        ]
    )
    assert planned.fetch == [] and len(planned.problems) == 1 and [w.name for w, _ in planned.skipped] == ["opt"]


def test_an_unreachable_host_fails_at_once(tmp_path):
    import socket
    import time

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    wf = _file(tmp_path, f"http://127.0.0.1:{port}/model.bin")
    t0 = time.perf_counter()
    planned = D.plan([wf])
    assert time.perf_counter() - t0 < 3
    assert planned.fetch == [] and "(127.0.0.1 cannot be reached: no network?)" in planned.problems[0]


def test_a_url_override_replaces_the_source(tmp_path, server, monkeypatch):
    wf = WeightFile(
        name="test-model",
        group="test",
        purpose="test network",
        licence="",
        path=tmp_path / "m" / "uv.ckpt",
        gdrive_id="no-such-id",
        size=10 * len(PAYLOAD),
    )
    assert D.url_variable(wf) == "VGGTFACE_MODELS_URL_TEST_MODEL"
    monkeypatch.setenv("VGGTFACE_MODELS_URL_TEST_MODEL", server.url("uv.ckpt"))
    assert D.source_url(wf) == server.url("uv.ckpt") and D.manual_command(wf).startswith(
        "curl -L -o uv.ckpt http://127.0.0.1:"
    )
    D.download(wf)  # a mirror is held to its own Content-Length, not to the official file's declared size
    assert wf.path.read_bytes() == PAYLOAD and server.requests == [("/uv.ckpt", None)]


def test_google_drive_through_gdown_is_checked_and_resumed(tmp_path, server, monkeypatch):
    if importlib.util.find_spec("gdown") is None:
        pytest.skip("gdown is not installed (the models extra: pip install -e '.[models]')")
    monkeypatch.setattr(D, "GDRIVE_URL", server.url("uc") + "?id={id}")
    wf = WeightFile(
        name="drive-model",
        group="test",
        purpose="drive network",
        licence="",
        path=tmp_path / "d" / "uv.ckpt",
        gdrive_id="abc",
        size=len(PAYLOAD),
    )
    assert D.manual_command(wf) == "gdown abc -O uv.ckpt"
    server.cut_after = 1_600_000
    with pytest.raises(UserError, match="Could not download uv.ckpt from Google Drive .*partial data is kept"):
        D.download(wf)
    state = D.check(wf)
    assert not wf.path.exists() and state.status == "partial" and state.size > 0  # gdown keeps what it wrote
    server.cut_after = None
    D.download(wf)
    assert wf.path.read_bytes() == PAYLOAD and D.read_record(wf.path)["sha256"] == SHA
    assert server.requests[-1][1] == f"bytes={state.size}-"
    assert not list(wf.path.parent.glob("uv.ckpt.part*"))


def test_a_hub_file_lives_in_the_hub_cache_and_is_checked_against_its_blob_name(tmp_path, monkeypatch):
    wf = WeightFile(
        name="hub-model",
        group="test",
        purpose="hub network",
        licence="",
        hub_repo="org/net",
        hub_revision="a" * 40,
        hub_filename="model.safetensors",
        size=5,
    )
    snap = tmp_path / "hf" / "hub" / "models--org--net" / "snapshots" / ("a" * 40) / "model.safetensors"
    assert D.file_path(wf) == snap and D.check(wf).status == "missing"
    blobs = snap.parents[2] / "blobs"
    blobs.mkdir(parents=True)
    (blobs / f"{SHA}.incomplete").write_bytes(PAYLOAD[:10])
    assert D.check(wf).status == "partial"
    (blobs / SHA).write_bytes(PAYLOAD)
    snap.parent.mkdir(parents=True)
    snap.symlink_to(blobs / SHA)
    assert D.check(wf).status == "present" and D.check(wf, verify=True).status == "checksum ok"
    (blobs / SHA).write_bytes(PAYLOAD[:-1] + bytes([PAYLOAD[-1] ^ 0xFF]))  # the last byte changed, whatever it was
    assert D.check(wf, verify=True).status == "checksum mismatch"
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    snap.unlink()
    assert D.blocked_reason(wf) == "HF_HUB_OFFLINE is set"
    assert "`huggingface-cli download org/net model.safetensors --revision aaaa" in D.refusal(
        wf, "HF_HUB_OFFLINE is set"
    )
