"""Writes the PLY fixtures of tests/fixtures/ with the real Open3D writer.

Run by hand (pip install open3d-cpu; Debian needs libusb-1.0-0): the files are committed, so
the tests need no Python. Each file holds the same 50 points, with normals and colours, as
Open3D writes them: binary little-endian doubles, and ASCII; plus a triangle mesh (vertex
element with normals and colours, and a face element).

    python3 tools/make_open3d_ply.py tests/fixtures
"""
import sys

import numpy as np
import open3d as o3d

out = sys.argv[1] if len(sys.argv) > 1 else "tests/fixtures"
rng = np.random.default_rng(7)
pts = np.column_stack([rng.uniform(-0.02, 0.02, 50), rng.uniform(-0.03, 0.03, 50), rng.uniform(0.28, 0.34, 50)])
np.savetxt(f"{out}/open3d_points.txt", pts, fmt="%.17g")
pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
pc.normals = o3d.utility.Vector3dVector(np.tile([0.0, 0.0, -1.0], (50, 1)))
pc.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (50, 3)))
o3d.io.write_point_cloud(f"{out}/open3d_binary.ply", pc, write_ascii=False)
o3d.io.write_point_cloud(f"{out}/open3d_ascii.ply", pc, write_ascii=True)
mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(pts), o3d.utility.Vector3iVector([[0, 1, 2], [2, 3, 4], [5, 6, 7]]))
mesh.compute_vertex_normals()
mesh.vertex_colors = pc.colors
o3d.io.write_triangle_mesh(f"{out}/open3d_mesh.ply", mesh, write_ascii=False)
