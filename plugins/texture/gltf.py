"""A binary glTF 2.0 (``.glb``) writer for one textured triangle mesh (numpy + json, no deps).

One scene, one node, one mesh primitive with POSITION, NORMAL, TEXCOORD_0 and uint32 indices,
one double-sided PBR material (metallic 0, roughness 1) whose base colour is the embedded PNG.
Vertices and normals are written as given, in the caller's frame and units, with no node
transform: the file holds the same points as the mesh it was made from. glTF viewers take +y
up and look from +z, which is the template frame's convention (y up, z out of the face).
glTF's texture coordinates have v = 0 at the top of the image, which is the baking
convention, so UVs are written as stored.
"""

from __future__ import annotations

import json
import struct

import numpy as np

_FLOAT, _UINT = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963


def _pad(data: bytes, fill: bytes = b"\x00") -> bytes:
    return data + fill * (-len(data) % 4)


def glb_bytes(vertices: np.ndarray, faces: np.ndarray, uvs: np.ndarray, png: bytes,
              normals: np.ndarray | None = None, name: str = "vggtface") -> bytes:
    """The .glb file of a mesh: vertices [N,3] (written as float32, as given), faces [F,3],
    uvs [N,2] (v down), ``png`` the texture image's PNG bytes; normals [N,3] optional (same
    frame as vertices)."""
    pos = np.asarray(vertices, dtype=np.float32)
    idx = np.asarray(faces, dtype=np.uint32).reshape(-1)
    tex = np.asarray(uvs, dtype=np.float32)
    chunks: list[bytes] = []
    views: list[dict] = []
    offset = 0

    def add(data: bytes, target: int | None = None) -> int:
        nonlocal offset
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        padded = _pad(data)
        chunks.append(padded)
        offset += len(padded)
        return len(views) - 1

    accessors = [
        {
            "bufferView": add(pos.tobytes(), _ARRAY_BUFFER),
            "componentType": _FLOAT,
            "count": len(pos),
            "type": "VEC3",
            "min": pos.min(0).tolist(),
            "max": pos.max(0).tolist(),
        },
        {"bufferView": add(tex.tobytes(), _ARRAY_BUFFER), "componentType": _FLOAT, "count": len(tex), "type": "VEC2"},
        {
            "bufferView": add(idx.tobytes(), _ELEMENT_ARRAY_BUFFER),
            "componentType": _UINT,
            "count": int(len(idx)),
            "type": "SCALAR",
            "min": [int(idx.min())] if len(idx) else [0],
            "max": [int(idx.max())] if len(idx) else [0],
        },
    ]
    attributes = {"POSITION": 0, "TEXCOORD_0": 1}
    if normals is not None:
        nrm = np.asarray(normals, dtype=np.float64)
        nrm = (nrm / np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-20)).astype(np.float32)
        accessors.append(
            {
                "bufferView": add(nrm.tobytes(), _ARRAY_BUFFER),
                "componentType": _FLOAT,
                "count": len(nrm),
                "type": "VEC3",
            }
        )
        attributes["NORMAL"] = len(accessors) - 1
    image_view = add(png)
    doc = {
        "asset": {"version": "2.0", "generator": "vggtface"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0, "name": name}],
        "meshes": [{"name": name, "primitives": [{"attributes": attributes, "indices": 2, "material": 0, "mode": 4}]}],
        "materials": [
            {
                "name": "face",
                "doubleSided": True,
                "pbrMetallicRoughness": {
                    "baseColorTexture": {"index": 0},
                    "metallicFactor": 0.0,
                    "roughnessFactor": 1.0,
                },
            }
        ],
        "textures": [{"source": 0, "sampler": 0}],
        "samplers": [{"magFilter": 9729, "minFilter": 9987, "wrapS": 33071, "wrapT": 33071}],
        "images": [{"bufferView": image_view, "mimeType": "image/png"}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": offset}],
    }
    js = _pad(json.dumps(doc, separators=(",", ":")).encode("utf-8"), b" ")
    binary = b"".join(chunks)
    total = 12 + 8 + len(js) + 8 + len(binary)
    return (
        struct.pack("<4sII", b"glTF", 2, total)
        + struct.pack("<I4s", len(js), b"JSON")
        + js
        + struct.pack("<I4s", len(binary), b"BIN\x00")
        + binary
    )
