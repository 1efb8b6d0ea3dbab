"""VGGT geometry backbone: an own, checkpoint-compatible, memory-lean implementation.

Modules: ``config`` (sizes, presets), ``layers``/``dino``/``aggregator``/``camera_head``/
``dpt_head``/``model`` (the network), ``weights`` (hub/local checkpoints), ``preprocess``,
``runtime`` (precision, model cache, inference) and ``plugin`` (the geometry plugins). The
device comes from :mod:`vggtface.device`, the unprojection from :mod:`vggtface.geometry`, the
benchmark (``vggtface bench vggt``) from :mod:`vggtface.bench.vggt`.
"""
