defaults:
  - /schema/export_scene@_here_
  - _self_
stage: export_scene
inputs:
  registrations: filter.registrations
  scene: input.scene
  model: input.model
model_path: ${oc.select:input.model,null}   # written into instances.json ("" for the demo)
