"""Articulated robots: a URDF's kinematic model, and each instance's joint angles fitted to the scan.

``load_kinematics`` reads the model file's kinematic tree (no joints for a mesh file);
``articulate`` fits, per registered instance, the base pose and the joint vector within the
URDF's limits (plugins/articulate/fit.py), and passes instances it cannot fit through on their
rigid pose, saying why.
"""
