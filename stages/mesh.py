"""mesh: the solved vertices with the template faces, the mouth interior removed.

Arrays: vertices f4 [N',3], faces i4 [F',3] (indexing ``vertices``), uvs f4 [N',2], kept i4
[N'] (template indices of the kept vertices). Files: mesh.ply, mesh.obj (+ material/texture
coordinates), cameras/ (COLMAP text model: cameras.txt, images.txt, points3D.txt) and the
frames it names under images/. Optional: extrinsic f4 [V,3,4] (the cameras in the mesh's frame;
``mesh.frame=template`` moves both to the template's).
"""

from vggtface.contracts import ArraySpec, StageContract

CONTRACT = StageContract(
    name="mesh",
    inputs=("solve", "template", "frames"),
    summary="output mesh with the template topology",
    arrays={
        "vertices": ArraySpec("float32", "K,3"),
        "faces": ArraySpec("int32", "F,3"),
        "uvs": ArraySpec("float32", "K,2"),
        "kept": ArraySpec("int32", "K"),
        "extrinsic": ArraySpec("float32", "V,3,4", optional=True, help="camera-from-world in the mesh's frame"),
    },
)
