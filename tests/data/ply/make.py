"""Write the PLY test files of tests/ply_formats.rs with other tools' writers.

Run from the repository root, in a virtual environment outside it:
    python -m venv /tmp/venv && /tmp/venv/bin/pip install plyfile numpy trimesh pymeshlab
    /tmp/venv/bin/python tests/data/ply/make.py

Every file holds the same square of four vertices (z = 0.25 x - 0.5 y) cut into two triangles,
or one quad where the format keeps polygons, with colours; the test reads each back.
"""

import numpy as np
import plyfile
import trimesh

OUT = "tests/data/ply/"
XYZ = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.25], [1.0, 1.0, -0.25], [0.0, 1.0, -0.5]])
RGB = np.array([[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30]], dtype=np.uint8)


def plyfile_mesh(name, text, byte_order, xyz_type, index_type, quad):
    # Properties in an unusual order (colour first, an extra "quality" between), the positions
    # as `xyz_type`.
    v = np.empty(
        4,
        dtype=[("red", "u1"), ("green", "u1"), ("blue", "u1"), ("quality", "f4"),
               ("x", xyz_type), ("y", xyz_type), ("z", xyz_type)],
    )
    v["red"], v["green"], v["blue"] = RGB[:, 0], RGB[:, 1], RGB[:, 2]
    v["quality"] = [0.5, 0.25, 1.0, 2.0]
    v["x"], v["y"], v["z"] = XYZ[:, 0], XYZ[:, 1], XYZ[:, 2]
    faces = [[0, 1, 2, 3]] if quad else [[0, 1, 2], [0, 2, 3]]
    f = np.empty(len(faces), dtype=[("vertex_indices", index_type, (len(faces[0]),)), ("flags", "i2")])
    f["vertex_indices"] = faces
    f["flags"] = 7
    # An element neither a vertex nor a face, which readers must read past.
    e = np.array([(0, 1), (1, 2)], dtype=[("vertex1", "i4"), ("vertex2", "i4")])
    elements = [
        plyfile.PlyElement.describe(v, "vertex"),
        plyfile.PlyElement.describe(f, "face", len_types={"vertex_indices": "u1"}),
        plyfile.PlyElement.describe(e, "edge"),
    ]
    plyfile.PlyData(elements, text=text, byte_order=byte_order,
                    comments=["written by plyfile for reefmap's tests"]).write(OUT + name)


plyfile_mesh("plyfile_ascii_quad.ply", True, "=", "f4", "i4", True)
plyfile_mesh("plyfile_le_double.ply", False, "<", "f8", "u4", False)
plyfile_mesh("plyfile_be_float_quad.ply", False, ">", "f4", "i4", True)
plyfile_mesh("plyfile_be_double.ply", False, ">", "f8", "u2", False)

mesh = trimesh.Trimesh(vertices=XYZ, faces=[[0, 1, 2], [0, 2, 3]], vertex_colors=RGB, process=False)
for encoding in ["ascii", "binary"]:
    with open(OUT + f"trimesh_{encoding}.ply", "wb") as out:
        out.write(trimesh.exchange.ply.export_ply(mesh, encoding=encoding))

# MeshLab's own writer (VCG, through pymeshlab: `pip install pymeshlab`): doubles, per-vertex
# normals (area-weighted, not unit), RGBA colours and a quality field, triangles only.
import pymeshlab

RGBA = np.hstack([RGB / 255.0, np.ones((4, 1))])
meshset = pymeshlab.MeshSet()
meshset.add_mesh(pymeshlab.Mesh(vertex_matrix=XYZ, face_matrix=np.array([[0, 1, 2], [0, 2, 3]]),
                                v_color_matrix=RGBA))
for binary, name in [(False, "ascii"), (True, "binary")]:
    meshset.save_current_mesh(OUT + f"meshlab_{name}.ply", binary=binary, save_vertex_color=True,
                              save_vertex_normal=True, save_face_color=True)
