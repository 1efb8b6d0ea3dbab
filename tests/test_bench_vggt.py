"""`vggtface bench vggt` on the tiny preset: rows, memory split and the printed table."""

from __future__ import annotations

import json

import pytest
import torch

from vggtface.bench import vggt as bench


def test_bench_in_process_rows_and_table(tmp_path, capsys):
    out = tmp_path / "rows.json"
    code = bench.main(
        ["--preset", "tiny", "--views", "2", "--size", "56", "--device", "cpu", "--in-process", "--json", str(out)]
    )
    assert code == 0
    rows = json.loads(out.read_text())
    assert [(r["views"], r["mode"]) for r in rows] == [(2, "lean"), (2, "keep-all")]
    for r in rows:
        assert r["seconds"] > 0 and r["finite_depth"] and r["param_mb"] > 0
        assert r["activation_mb"] is not None and r["peak_rss_mb"] >= r["activation_mb"]
    assert rows[0]["param_mb"] == rows[1]["param_mb"]  # one model, two ways of running it
    lines = capsys.readouterr().out.splitlines()
    header = lines[0].split()
    assert header[:6] == ["preset", "device", "dtype", "views", "mode", "seconds"] and "activation_mb" in header
    printed = {line.split()[4]: line.split() for line in lines[2:4]}
    act = header.index("activation_mb")
    assert [float(printed[m][act]) for m in ("lean", "keep-all")] == [r["activation_mb"] for r in rows]


def test_lean_mode_holds_fewer_aggregator_layers_than_keep_all_for_the_same_depth():
    """What the lean/keep-all activation split measures, without allocator noise: the bytes of
    aggregator outputs held for the heads."""
    from dataclasses import replace

    from vggtface.plugins.vggt.config import resolve_config
    from vggtface.plugins.vggt.model import build_model, init_random_

    tiny = resolve_config("tiny")
    deep = replace(tiny, aggregator=replace(tiny.aggregator, depth=8)).validate()  # the heads read 5 of 8 layers
    model = init_random_(build_model(deep, point_head=False), device="cpu", dtype=torch.float32).eval()
    held: dict[str, int] = {}
    images = torch.rand(1, 3, 3, 56, 56, generator=torch.Generator().manual_seed(0))
    outs = {}
    for mode, keep_all, chunk in (("lean", False, 1), ("keep-all", True, None)):
        hook = model.aggregator.register_forward_hook(
            lambda m, a, kw, out, mode=mode: held.__setitem__(
                mode, sum(t.numel() * t.element_size() for t in out.values())
            ),
            with_kwargs=True,
        )
        with torch.inference_mode():
            outs[mode] = model(images, keep_all=keep_all, frames_chunk=chunk)
        hook.remove()
    depth = model.cfg.aggregator.depth
    kept = len(model.kept_layers())
    assert kept < depth and held["lean"] * depth == held["keep-all"] * kept  # bytes in proportion to the layers held
    torch.testing.assert_close(outs["lean"]["depth"], outs["keep-all"]["depth"], rtol=1e-5, atol=1e-6)


def test_bench_subprocess_worker_and_build_only(tmp_path, capsys):
    out = tmp_path / "rows.json"
    assert bench.main(["--preset", "tiny", "--build-only", "--dtype", "float32", "bfloat16", "--json", str(out)]) == 0
    rows = {r["dtype"]: r for r in json.loads(out.read_text())}
    assert set(rows) == {"float32", "bfloat16"} and all(
        r["mode"] == "build" and "error" not in r for r in rows.values()
    )
    assert rows["bfloat16"]["params_million"] == rows["float32"]["params_million"] > 0
    assert rows["bfloat16"]["param_mb"] * 2 == pytest.approx(rows["float32"]["param_mb"], abs=0.15)  # 2 of 4 bytes
    ratio = rows["bfloat16"]["model_mb"] / rows["float32"]["model_mb"]
    assert f"model memory bfloat16 / float32: {ratio:.0%}" in capsys.readouterr().out


def test_format_table_ratios():
    rows = [
        {
            "preset": "p",
            "device": "cpu",
            "dtype": "float32",
            "views": 4,
            "mode": "lean",
            "seconds": 9.0,
            "activation_mb": 50.0,
        },
        {
            "preset": "p",
            "device": "cpu",
            "dtype": "float32",
            "views": 4,
            "mode": "keep-all",
            "seconds": 10.0,
            "activation_mb": 100.0,
        },
    ]
    table = bench.format_table(rows)
    assert "p float32 4 views: lean/keep-all activation 50%, time 0.90x" in table
