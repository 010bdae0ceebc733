# @package _global_
# Articulated robots (plugins/articulate): with a URDF model (input.model=robot.urdf) each instance's
# base pose and joint angles are fitted to the scan after the filter; instances of a mesh model pass
# through on their rigid pose. `articulate=none` leaves both nodes out, and the exports, the evaluation
# and the report read the filter's poses again.
defaults:
  - /schema/articulate@articulate
  - /schema/load_kinematics@kinematics
  - _self_

kinematics:
  stage: load_kinematics
  path: ${oc.select:input.model,null}
  name: ${oc.select:input.model_name,null}
  package_paths: ${oc.select:input.urdf.package_paths,[]}
  joints: ${oc.select:input.urdf.joints,null}
  robot: ${oc.select:input.demo.robot,null}   # the built-in demo's robot (no model file)

articulate:
  stage: articulate
  inputs:
    registrations: filter.registrations
    kinematics: kinematics.kinematics
    scene: preprocess.scene_fine
  model: ${kinematics.model}

# What reads the instances reads the articulated ones (the same poses for a mesh model); instances.json
# gains each instance's joints and per-link residuals, scene.glb, scene.xml and scene.mcap place a
# URDF model's instances link by link at the fitted joints (a mesh model's stay rigid).
export:
  inputs:
    registrations: articulate.registrations
    articulations: articulate.articulations
    kinematics: kinematics.kinematics
evaluate:
  inputs:
    registrations: articulate.registrations
sim:
  inputs:
    registrations: articulate.registrations
    articulations: articulate.articulations
    kinematics: kinematics.kinematics
report:
  inputs:
    registrations: articulate.registrations
