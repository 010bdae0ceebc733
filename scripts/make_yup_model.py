"""Writes the demo cell as scan.ply, its UR10 exported with y up as ur10_yup.stl (as some CAD tools
write it) and the matching gt.json into the working directory, for docs/BENCHMARKS.md's "A model
file with another up axis"."""

import json

import numpy as np
import open3d as o3d
import trimesh

from plugins.synth.demo import DemoConfig, make_demo_scene

cell = make_demo_scene(DemoConfig())
turn = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # the UR10's +z becomes -y
trimesh.Trimesh(cell.model_vertices @ turn.T, cell.model_faces, process=False).export("ur10_yup.stl")
cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cell.scene_points.astype(float)))
o3d.io.write_point_cloud("scan.ply", cloud)
gt = np.asarray(cell.gt_poses).reshape(-1, 4, 4).copy()
gt[:, :3, :3] = gt[:, :3, :3] @ turn.T
with open("gt.json", "w") as handle:
    json.dump({"units": "m", "instances": [{"T": T.tolist()} for T in gt]}, handle)
