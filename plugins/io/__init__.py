"""Inputs: the source stages (inputs.py: ``load_inputs``, ``load_model``) and the file readers they
use (readers.py: scans and meshes; urdf.py: URDF robots; checks.py: unit and sampling checks)."""
