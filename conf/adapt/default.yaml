# The adaptation node (plugins/adapt/adapt.py, stage adapt_mrg): the shipped network fine-tuned on
# synthetic cells of the model's robot, mixed with cells of the robots it was trained on, validated
# every epoch on cells it did not train on; the best epoch wins (the shipped network included).
# Every field of AdaptConfig can be set here or as adapt.<field>=... (e.g. adapt.budget_minutes=10).
defaults:
  - /schema/adapt_mrg@_here_
  - _self_
stage: adapt_mrg
model: ${input.model}
model_units: ${oc.select:input.model_units,m}
urdf:
  package_paths: ${input.urdf.package_paths}
  joints: ${input.urdf.joints}
work_dir: runs/adapted      # relative to the directory you run from: cells, samples, the resumable training
progress: ${oc.select:progress,true}   # the top-level progress=false turns its bars off too
