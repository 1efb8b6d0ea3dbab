"""Synthetic captures with ground truth and seeded backbone/UV observation models.

``make_capture`` deforms a template into a ground-truth face and renders phone-like views;
``write_capture``/``load_capture`` store it; ``geometry_observation``/``uv_observation`` give
what a VGGT-like backbone and a Pixel3DMM-like UV network would report (levels ``none``,
``low``, ``typical``, ``hard``, ``stress``; see :mod:`vggtface.synth.noise`).
Imports only numpy at module level (scipy, trimesh and PIL inside functions).
"""

from .capture import LEVELS, SyntheticCapture, load_capture, make_capture, write_capture
from .noise import LEVELS as NOISE_LEVELS
from .noise import NoiseLevel, geometry_observation, noise_level, uv_observation

__all__ = [
    "LEVELS", "NOISE_LEVELS", "NoiseLevel", "SyntheticCapture", "geometry_observation", "load_capture",
    "make_capture", "noise_level", "uv_observation", "write_capture",
]
