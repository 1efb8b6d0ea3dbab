"""vggtface.objio: the OBJ text trimesh reads back as written, and its material."""

from __future__ import annotations

import io

import numpy as np
import trimesh

from vggtface.objio import mtl_bytes, obj_bytes


def _quad():
    v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.5]], dtype=np.float64) * 0.1234567
    f = np.array([[0, 1, 2], [0, 2, 3]])
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.25, 0.75]])
    return v, f, uv


def test_an_obj_with_uvs_reads_back_with_its_vertices_faces_and_uvs():
    v, f, uv = _quad()
    text = obj_bytes(v, f, uv, mtl="mesh.mtl").decode("ascii")
    assert "mtllib mesh.mtl\nusemtl face\n" in text and "f 1/1 2/2 3/3\n" in text
    mesh = trimesh.load(io.BytesIO(text.encode()), file_type="obj", process=False, maintain_order=True)
    np.testing.assert_allclose(mesh.vertices, v, rtol=1e-6)
    np.testing.assert_array_equal(mesh.faces, f)
    np.testing.assert_allclose(mesh.visual.uv, uv, atol=1e-7)


def test_an_obj_without_uvs_has_plain_faces():
    v, f, _ = _quad()
    text = obj_bytes(v, f).decode("ascii")
    assert "vt " not in text and "mtllib" not in text
    assert text.splitlines()[-2:] == ["f 1 2 3", "f 1 3 4"]


def test_the_material_names_the_texture_only_when_given():
    assert b"map_Kd texture.png\n" in mtl_bytes("texture.png")
    assert b"map_Kd" not in mtl_bytes() and mtl_bytes().startswith(b"newmtl face\n")
