"""Small random Pixel3DMM UV checkpoints for tests, written in the official Lightning layout.

Random weights, so their UV maps mean nothing; the files exercise the real loading and network
code (our network is checked against the official one in tests/plugins/test_pixel3dmm_parity.py).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

TINY_BACKBONE = {"backbone_dim": 48, "backbone_depth": 1, "backbone_heads": 3}
"""A ViT smaller than any timm preset (the sizes follow from the weights when loading)."""


def tiny_cfg(**model) -> dict:
    """A stored config on the UV path: the flags base.yaml has, with tiny head sizes."""
    base = {
        "encoder_backbone": "vit_small_patch16_224.dino", "feature_map_type": "DINO", "prediction_type": ["uv_map"],
        "finetune_backbone": False, "use_pos_enc": False, "prior_input": False, "use_uv_enc": False,
        "use_plucker": False, "n_facial_components": 0, "conv_dec": True, "pred_conf": False,
        "pred_disentangled": False, "embedding_dim": 16, "num_layers": 1, "num_heads": 2, "view_embed_dim": 4,
        "attn_drop": 0.2,
    }
    base.update(model)
    return {"n_views": 2, "exp_name": "tiny-test", "model": base}


def tiny_state(cfg: dict, seed: int = 0) -> dict:
    """A random state dict (checkpoint names, ``net.`` prefix) for ``cfg`` with the tiny backbone,
    plus the tensors a real checkpoint holds that the UV path never reads."""
    import torch

    from vggtface.plugins.pixel3dmm.network import Pixel3DMMUVNet
    from vggtface.plugins.pixel3dmm.spec import spec_from_config

    torch.manual_seed(seed)
    net = Pixel3DMMUVNet(replace(spec_from_config(cfg), **TINY_BACKBONE))
    with torch.no_grad():
        for name, p in net.named_parameters():
            if name in ("view_embed", "patch_pos_enc"):
                p.normal_(0, 0.5)
    state = {f"net.{k}": v.detach().clone() for k, v in net.state_dict().items()}
    state["net.vol_decoder.norm.weight"] = torch.ones(cfg["model"]["embedding_dim"])
    state["net.vol_decoder.norm.bias"] = torch.zeros(cfg["model"]["embedding_dim"])
    state["vertex_weight_mask"] = torch.ones(1, 5023, 3)
    return state


def write_tiny_checkpoint(path: Path, seed: int = 0, cfg: dict | None = None) -> Path:
    """A Lightning-layout checkpoint (``hyper_parameters.cfg`` a plain dict) at ``path``."""
    import torch

    cfg = cfg or tiny_cfg()
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"epoch": 0, "global_step": 0, "hparams_name": "kwargs", "hyper_parameters": {"cfg": cfg},
                "state_dict": tiny_state(cfg, seed)}, path)
    return path
