# @package _global_
# Paper Tables 3 and 4: the IFT's modules (RAM, NMM) on and off, and the IFT itself. These switch
# the architecture, so each row needs its own checkpoint, trained with the same switches:
#
#   python -m plugins.mrg.train out_dir=runs/mrg/ablations/no_ram model.use_ram=false  (+ the default run's settings)
#   python -m plugins.mrg.train out_dir=runs/mrg/ablations/no_nmm model.use_nmm=false
#   python -m plugins.mrg.train out_dir=runs/mrg/ablations/no_ram_nmm model.use_ram=false model.use_nmm=false
#   python -m plugins.mrg.train out_dir=runs/mrg/ablations/no_ift model.use_ift=false
#   python -m mrg_pipeline +experiment=ablation_modules
#
# A row whose checkpoint is missing, or whose switches differ from its checkpoint's, stops with an
# error naming the file and the field.
defaults:
  - _mrg_ablation
  - _self_

compare:
  rows:
    "RAM + NMM (MRG)": {method: mrg}
    "NMM only": {method: mrg, estimator: {use_ram: false, checkpoint: runs/mrg/ablations/no_ram/model.pt}}
    "RAM only": {method: mrg, estimator: {use_nmm: false, checkpoint: runs/mrg/ablations/no_nmm/model.pt}}
    "neither": {method: mrg, estimator: {use_ram: false, use_nmm: false,
                                         checkpoint: runs/mrg/ablations/no_ram_nmm/model.pt}}
    "no IFT": {method: mrg, estimator: {use_ift: false, checkpoint: runs/mrg/ablations/no_ift/model.pt}}
