"""texture: a colour texture in the template's UV layout, baked from the frames with the solved cameras.

Arrays: texture u8 [T,T,3] (texel (col, row) holds UV ((col + 0.5) / T, (row + 0.5) / T); row 0
is v = 0, the template's layout), views u8 [T,T] (views blended into each texel; 0 = filled
from the neighbours or outside the layout). Files: texture.png, mesh.obj + mesh.mtl (the mesh
stage's mesh with ``vt`` = (u, 1 - v), OBJ's bottom-up convention), mesh.glb (binary glTF,
texture embedded). Attrs: seen/filled shares, colour gains per view, seconds per step.
"""

from vggtface.contracts import ArraySpec, StageContract


def _square(result):
    t = result.arrays.get("texture")
    if t is not None and t.ndim == 3 and t.shape[0] != t.shape[1]:
        return f"the texture must be square, got {list(t.shape[:2])}"
    return None


CONTRACT = StageContract(
    name="texture",
    inputs=("mesh", "solve", "frames", "uv"),
    summary="UV texture baked from the frames (PNG, OBJ+MTL, GLB)",
    arrays={
        "texture": ArraySpec("uint8", "T,T,3", help="RGB texture in the template's UV layout"),
        "views": ArraySpec("uint8", "T,T", help="views blended per texel (0 = filled)"),
    },
    extra_checks=(_square,),
)
