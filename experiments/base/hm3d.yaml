# Co-VisiON HM3D. The one line a user edits: export COVIS_HM3D_ROOT='/data/covision/hvgg/part*'
# HM3D ships no split file: a scene-disjoint 90/10 split is generated with the seed.
data:
  train_roots: ["${oc.env:COVIS_HM3D_ROOT,data/covision/hvgg/part*}"]
  split_file: null
  train_ratio: 0.9
