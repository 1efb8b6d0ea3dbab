"""TEST DOUBLE inputs of the solve stage: ArtifactDouble views carrying a SolveProblem."""

from __future__ import annotations

import numpy as np

from tests.doubles.artifact_double import ArtifactDouble


def inputs_from_problem(problem, template_uvs=None) -> dict:
    """Stage inputs (tracks, fusion, geometry, template, and uv where it has face masks, with its
    occluder masks) carrying a SolveProblem (its depth maps, or maps without a surface: depth 0 everywhere)."""
    v, n = problem.visible.shape
    w, h = problem.image_size
    if template_uvs is None:
        template_uvs = problem.uvs if problem.uvs is not None else np.zeros((n, 2), np.float32)
    uvs = np.asarray(template_uvs)
    tracks = ArtifactDouble(
        {
            "tracks": problem.tracks.astype(np.float32),
            "visible": problem.visible,
            "uv_distance": np.zeros((v, n), np.float32),
            "points": np.repeat(problem.points[None].astype(np.float32), v, 0),
        }
    )
    fusion = ArtifactDouble({"points": problem.points.astype(np.float32), "seen": problem.seen})
    geometry = ArtifactDouble(
        {
            "extrinsic": problem.extrinsic.astype(np.float32),
            "intrinsic": problem.intrinsic.astype(np.float32),
            "depth": problem.depth.astype(np.float32) if problem.depth is not None else np.zeros((v, h, w), np.float32),
        }
    )
    template_arrays = {
        "vertices": problem.template.astype(np.float32),
        "faces": problem.faces.astype(np.int32),
        "uvs": uvs.astype(np.float32),
    }
    if problem.eye_rims is not None:  # all the rims as one region: from_inputs joins left_eye and right_eye anyway
        template_arrays["regions/left_eye"] = np.asarray(problem.eye_rims, np.int32)
    template = ArtifactDouble(template_arrays)
    inputs = {"tracks": tracks, "fusion": fusion, "geometry": geometry, "template": template}
    if problem.mask is not None:
        uv = {"mask": np.asarray(problem.mask, np.float32)}
        if problem.occluder is not None:
            uv["occluder"] = np.asarray(problem.occluder, np.float32)
        inputs["uv"] = ArtifactDouble(uv, {"mask": problem.mask_method} if problem.mask_method else None)
    return inputs
