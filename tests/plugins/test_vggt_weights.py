"""Loading VGGT checkpoints: formats, strictness, lazy reading, dtype, hub errors (no network), and
through the CLI: no network and no cached weights fail at once."""

from __future__ import annotations

import hashlib
import pickle

import numpy as np
import pytest

import torch  # noqa: E402 (a required dependency: never skipped)
from safetensors.torch import save_file  # noqa: E402

from tests.cli_support import cli_process, closed_port, synth_capture  # noqa: E402
from vggtface.errors import UserError  # noqa: E402
from vggtface.plugins.vggt import weights as W  # noqa: E402
from vggtface.plugins.vggt.config import PRESETS  # noqa: E402
from vggtface.plugins.vggt.model import build_model, init_random_  # noqa: E402

CFG = PRESETS["tiny"]


@pytest.fixture(scope="module")
def tiny_state():
    """A random tiny network's state dict, plus point/track-head tensors the depth build must skip."""
    model = init_random_(build_model(CFG, point_head=True), seed=3)
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    state["track_head.fnet.weight"] = torch.ones(4, 4)
    return state


def _write(tmp_path, state, name):
    path = tmp_path / name
    if name.endswith(".safetensors"):
        save_file(state, str(path))
    else:
        torch.save(state, path)
    return path


def _images():
    return torch.rand(1, 2, 3, 42, 56, generator=torch.Generator().manual_seed(0))


@pytest.mark.parametrize("name", ["w.safetensors", "w.pt"])
def test_both_formats_load_strictly_and_reproduce_the_network(tmp_path, tiny_state, name):
    path = _write(tmp_path, tiny_state, name)
    model = W.load_into(build_model(CFG, point_head=False), path).eval()
    for k, v in model.state_dict().items():
        assert torch.equal(v, tiny_state[k]), k
    reference = build_model(CFG, point_head=False)
    reference.load_state_dict({k: tiny_state[k] for k in reference.state_dict()}, assign=True)
    with torch.inference_mode():
        a, b = model(_images()), reference.eval()(_images())
    assert torch.equal(a["depth"], b["depth"]) and torch.equal(a["pose_enc"], b["pose_enc"])


def test_only_built_modules_are_read(tmp_path, tiny_state, monkeypatch):
    path = _write(tmp_path, tiny_state, "w.safetensors")
    read = []
    original = W._Reader.tensor
    monkeypatch.setattr(W._Reader, "tensor", lambda self, key: read.append(key) or original(self, key))
    model = W.load_into(build_model(CFG, point_head=False), path)
    assert sorted(read) == sorted(model.state_dict())
    assert not any(k.startswith(("point_head.", "track_head.")) for k in read)


def test_dtype_option_converts_weights(tmp_path, tiny_state):
    path = _write(tmp_path, tiny_state, "w.safetensors")
    model = W.load_into(build_model(CFG), path, dtype=torch.bfloat16)
    assert {p.dtype for p in model.parameters()} == {torch.bfloat16}
    fp32 = W.load_into(build_model(CFG), path)
    ratio = sum(p.numel() * p.element_size() for p in model.parameters()) / sum(
        p.numel() * p.element_size() for p in fp32.parameters()
    )
    assert ratio == 0.5


def test_renamed_key_names_both_the_missing_and_the_unexpected_parameter(tmp_path, tiny_state):
    state = dict(tiny_state)
    state["depth_head.norm.weight_renamed"] = state.pop("depth_head.norm.weight")
    path = _write(tmp_path, state, "renamed.pt")
    with pytest.raises(UserError) as err:
        W.load_into(build_model(CFG), path)
    msg = str(err.value)
    assert str(path) in msg
    assert "1 missing parameter(s) (depth_head.norm.weight)" in msg
    assert "1 unexpected parameter(s) (depth_head.norm.weight_renamed)" in msg


def test_wrong_shape_is_reported_with_both_shapes(tmp_path, tiny_state):
    state = dict(tiny_state)
    state["camera_head.embed_pose.bias"] = torch.zeros(7)
    path = _write(tmp_path, state, "shape.safetensors")
    with pytest.raises(UserError, match=r"camera_head\.embed_pose\.bias is \[7\], expected \[64\]") as err:
        W.load_into(build_model(CFG), path)
    assert str(path) in str(err.value)


def test_missing_file_and_unknown_suffix(tmp_path):
    missing = tmp_path / "nothing.safetensors"
    with pytest.raises(UserError, match="does not exist") as err:
        W.resolve_file(W.local_source(missing))
    assert str(missing) in str(err.value) and "huggingface-cli download facebook/VGGT-1B model.safetensors" in str(
        err.value
    )
    with pytest.raises(UserError, match="unknown type"):
        W.local_source(tmp_path / "weights.npz")


class _NotATensor:
    pass


def test_pt_with_pickled_objects_is_refused_by_weights_only(tmp_path):
    path = tmp_path / "evil.pt"
    torch.save({"aggregator.camera_token": _NotATensor()}, path)
    with pytest.raises(UserError, match="weights_only=True") as err:
        W.read_state_dict(path, {}, ("aggregator.",))
    assert str(path) in str(err.value)
    assert isinstance(err.value.__cause__, pickle.UnpicklingError)


def test_corrupt_safetensors_is_a_user_error(tmp_path):
    path = tmp_path / "bad.safetensors"
    path.write_bytes(b"not a safetensors file")
    with pytest.raises(UserError, match="not a valid safetensors file"):
        W.read_state_dict(path, {}, ("aggregator.",))


def test_hub_offline_and_not_cached_gives_the_manual_download_command(tmp_path, monkeypatch):
    import huggingface_hub.constants as constants

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setattr(constants, "HF_HUB_OFFLINE", True)
    source = W.hub_source()
    with pytest.raises(UserError) as err:
        W.fetch_hub_file(source, cache_dir=str(tmp_path))  # the real hf_hub_download, offline
    msg = str(err.value)
    assert "facebook/VGGT-1B@860abec7937da0a4c03c41d3c269c366e82abdf9/model.safetensors" in msg
    assert "not in the Hugging Face cache" in msg
    assert "huggingface-cli download facebook/VGGT-1B model.safetensors --revision 860abec" in msg
    assert "weights=/path/to/model.safetensors" in msg


def test_hub_download_error_kinds(monkeypatch):
    import huggingface_hub
    from huggingface_hub.errors import LocalEntryNotFoundError

    def offline(*args, **kwargs):
        raise LocalEntryNotFoundError("no connection")

    monkeypatch.setattr(huggingface_hub, "hf_hub_download", offline)
    with pytest.raises(UserError, match="cannot be downloaded"):
        W.fetch_hub_file(W.hub_source("facebook/VGGT-1B-Commercial", filename="model.pt"))

    def broken(*args, **kwargs):
        raise ConnectionError("connection reset")

    monkeypatch.setattr(huggingface_hub, "hf_hub_download", broken)
    with pytest.raises(UserError, match="Could not download VGGT weights facebook/VGGT-1B-Commercial@main"):
        W.fetch_hub_file(W.hub_source("facebook/VGGT-1B-Commercial"))
    with pytest.raises(UserError, match="Unknown VGGT hub repository"):
        W.hub_source("someone/else")


def test_cached_hub_file_and_identity(tmp_path, monkeypatch):
    rev = W.HUB_REPOS["facebook/VGGT-1B"]["revision"]
    snap = tmp_path / "models--facebook--VGGT-1B" / "snapshots" / rev
    snap.mkdir(parents=True)
    (snap / "model.safetensors").write_bytes(b"0")
    source = W.hub_source()
    assert W.cached_hub_file(source, cache_dir=str(tmp_path)) == snap / "model.safetensors"
    assert W.cached_hub_file(W.hub_source(filename="model.pt"), cache_dir=str(tmp_path)) is None
    # a branch revision is resolved to the cached commit in the identity
    monkeypatch.setattr(W, "cached_hub_file", lambda s, cache_dir=None: snap / "model.safetensors")
    branch = W.hub_source(revision="main")
    assert W.source_identity(branch) == f"hf:facebook/VGGT-1B@{rev}/model.safetensors"


def test_local_identity_is_sha256_and_size(tmp_path):
    path = tmp_path / "w.safetensors"
    data = np.arange(1000, dtype=np.uint8).tobytes()
    path.write_bytes(data)
    ident = W.source_identity(W.local_source(path))
    assert ident == f"sha256:{hashlib.sha256(data).hexdigest()} size:{len(data)}"


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_loaded_tensors_stay_valid_after_the_file_is_closed(tmp_path, tiny_state, dtype):
    import gc

    path = _write(tmp_path, tiny_state, "w.safetensors")
    model = W.load_into(build_model(CFG), path, dtype=dtype)
    gc.collect()
    for k, v in model.state_dict().items():
        assert torch.equal(v, tiny_state[k].to(dtype)), k


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return synth_capture(tmp_path_factory.mktemp("synth") / "capture")


@pytest.mark.parametrize("offline", ["endpoint", "HF_HUB_OFFLINE"])
def test_no_network_and_no_cached_weights_fail_in_a_second(capture, tmp_path, offline):
    env = {"HF_HOME": str(tmp_path / "hf"), "HF_ENDPOINT": f"http://127.0.0.1:{closed_port()}"}
    if offline == "HF_HUB_OFFLINE":
        env["HF_HUB_OFFLINE"] = "1"
    proc, seconds = cli_process(
        ["run", str(capture), "-w", str(tmp_path / "ws"), "--set", "template=procedural", "--set", "uv=oracle"], **env
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr  # one sentence: what, why, command, path
    rev = "860abec7937da0a4c03c41d3c269c366e82abdf9"
    snap = tmp_path / "hf" / "hub" / "models--facebook--VGGT-1B" / "snapshots" / rev
    assert f"is not at {snap / 'model.safetensors'} and cannot be downloaded" in lines[0]
    assert "(HF_HUB_OFFLINE is set)" in lines[0] or "(127.0.0.1 cannot be reached: no network?)" in lines[0]
    assert "`huggingface-cli download facebook/VGGT-1B model.safetensors --revision 860abec" in lines[0]
    assert seconds < 15, seconds  # the interpreter's start-up; huggingface_hub's retries took 28 s
    assert not (tmp_path / "ws" / "template").exists()
