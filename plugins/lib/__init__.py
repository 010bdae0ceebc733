"""The geometry library the stages share; it registers no stage and imports no stage package.

    clouds.py   point clouds: voxel downsampling, duplicates, resolution and noise, outliers,
                normals and their orientation, the floor plane
    icp.py      ICP: one rigid update from matched pairs, the loops with pairs from the model or
                from the scene, fast axis-aligned crops of a cloud
    meshes.py   triangle meshes: face areas, area-uniform surface sampling, decimation
    urdf.py     reading URDFs: the installed robot data packages, mesh URIs, xacro, a loaded
                model's triangles
    voxels.py   voxel grids: each point's voxel, per-voxel means, majority labels

Stages import what they use (``from plugins.lib import clouds``); the engine puts the source of
every library module a stage imports into that stage's cache key, so editing a helper
invalidates exactly the results computed with it.
"""
