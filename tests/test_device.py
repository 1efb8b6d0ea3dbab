"""One device answer for every plugin (vggtface.device.pick_device), one device syntax for their params."""

from __future__ import annotations

import pytest

from vggtface.device import pick_device
from vggtface.errors import UserError

import torch  # noqa: E402 (a required dependency: never skipped)


def test_auto_and_explicit_devices():
    want = "cuda" if torch.cuda.is_available() else "mps" if torch.backends.mps.is_available() else "cpu"
    assert pick_device("auto") == want
    assert pick_device("cpu") == "cpu"
    with pytest.raises(UserError, match=r"Parameter 'device' must be auto, cpu, cuda, cuda:N or mps, not 'gpu'"):
        pick_device("gpu")
    with pytest.raises(UserError, match=r"Parameter 'uv\.device' must be"):
        pick_device("cuda:x", param="uv.device")


@pytest.mark.skipif(torch.cuda.is_available(), reason="checks the message on a machine without CUDA")
def test_cuda_without_a_gpu_names_the_parameter_and_the_fix():
    for name in ("cuda", "cuda:1"):
        with pytest.raises(
            UserError, match=rf"Parameter 'device' is {name} but torch sees no CUDA GPU: use device=auto or device=cpu"
        ):
            pick_device(name)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_cuda_index_beyond_the_gpus_is_refused():
    n = torch.cuda.device_count()
    assert pick_device(f"cuda:{n - 1}") == f"cuda:{n - 1}"
    with pytest.raises(UserError, match=f"torch sees {n} CUDA GPU"):
        pick_device(f"cuda:{n}")


@pytest.mark.parametrize(
    "value, ok",
    [
        ("cuda:1", True),
        ("cuda", True),
        ("cpu", True),
        ("mps", True),
        ("auto", True),
        ("gpu", False),
        ("cuda:x", False),
        ("cuda1", False),
    ],
)
def test_one_device_syntax_for_geometry_and_uv(value, ok):
    from vggtface.registry import load, make_params

    for stage, name in (("geometry", "vggt"), ("uv", "pixel3dmm")):
        plugin = load(stage, name)
        if ok:
            assert make_params(stage, plugin, {"device": value}).device == value
        else:
            with pytest.raises(UserError, match=rf"{stage}\.device"):
                make_params(stage, plugin, {"device": value})
