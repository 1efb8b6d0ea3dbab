"""An ``s3://`` batch root on a real S3-compatible server (moto's server mode) on 127.0.0.1:
the batch runs, writes batch.csv there, and `vggtface run` on one capture under that URL is a
full cache hit. The server speaks HTTP like S3; the client (s3fs, botocore) is not mocked."""

from __future__ import annotations

import json

import pytest

from tests.batch_support import SETS, captures, set_args
from vggtface.artifacts import LOCK_NAME
from vggtface.batch import read_status, run_batch
from vggtface.cli import main

moto_server = pytest.importorskip("moto.server", reason="moto[server] is in the test extra")
pytest.importorskip("s3fs", reason="s3fs is in the test extra")

BUCKET = "vggtface-batch"
UNTIL = "geometry"  # S3 round trips are slow: the first three stages show the store rules over S3


@pytest.fixture
def s3(monkeypatch):
    """A moto S3 server on the loopback address with one bucket; fsspec (here and in the worker
    processes, through FSSPEC_S3) pointed at it. Yields the bucket's fsspec file system."""
    import fsspec
    import fsspec.config

    server = moto_server.ThreadedMotoServer(ip_address="127.0.0.1", port=0, verbose=False)
    server.start()
    host, port = server.get_host_and_port()
    opts = {"endpoint_url": f"http://{host}:{port}", "key": "testing", "secret": "testing"}
    monkeypatch.setenv("FSSPEC_S3", json.dumps(opts))
    monkeypatch.setenv("AWS_ACCESS_KEY_ID", "testing")
    monkeypatch.setenv("AWS_SECRET_ACCESS_KEY", "testing")
    monkeypatch.setitem(fsspec.config.conf, "s3", dict(opts))
    fs = fsspec.filesystem("s3", skip_instance_cache=True, **opts)
    fs.mkdir(BUCKET)
    yield fs
    fsspec.filesystem("s3").clear_instance_cache()
    server.stop()


def test_s3_root_batch_then_run_is_a_cache_hit(s3, tmp_path_factory, capsys):
    caps = captures(tmp_path_factory.getbasetemp())
    root = f"s3://{BUCKET}/study"
    summary = run_batch([str(caps["c0"])], root, sets=SETS, until=UNTIL, workers={"cpu": 1})
    assert [r["status"] for r in summary.rows] == ["done"], [r["error"] for r in summary.rows]
    assert summary.rows[0]["workspace"] == f"{root}/c0"
    keys = s3.find(f"{BUCKET}/study")
    assert f"{BUCKET}/study/batch.csv" in keys and any(
        k.startswith(f"{BUCKET}/study/c0/geometry/") and k.endswith("/zarr.json") for k in keys
    )
    assert not any("/.tmp-" in k or k.endswith(LOCK_NAME) for k in keys)  # committed stores only, locks released
    assert [(r["name"], r["status"]) for r in read_status(root)] == [("c0", "done")]

    capsys.readouterr()
    assert main(["run", str(caps["c0"]), "-w", f"{root}/c0", "--until", UNTIL, *set_args()]) == 0
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("  ") and "output:" not in line]
    assert [line.split()[0] for line in lines] == ["template", "frames", "geometry"] and all(
        "cached" in line for line in lines
    )
    assert sorted(s3.find(f"{BUCKET}/study", refresh=True)) == sorted(keys)  # the cache hit wrote nothing
