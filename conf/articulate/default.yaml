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
    # the fits the filter's explained-scene bound rejected, judged again with the joints fitted,
    # on the fine model cloud the filter judged them on, by the filter's own bound
    candidates: filter.candidates
    model: preprocess.model_fine
  model: ${kinematics.model}
  overlap_factor: ${oc.select:filter.overlap_factor,1.5}
  min_overlap_explained: ${oc.select:filter.min_overlap_explained,0.15}
  explain_band_factor: ${oc.select:filter.explain_band_factor,6.0}
  mount_clearance_factor: ${oc.select:filter.mount_clearance_factor,1.0}
  max_unexplained: ${oc.select:filter.max_unexplained,0.3}
  unexplained_slope: ${oc.select:filter.unexplained_slope,0.75}
  max_shared: ${oc.select:filter.max_shared,0.5}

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
