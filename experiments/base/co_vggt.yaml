# The Co-VGGT head on a frozen VGGT-1B (paper Sec. 3; constants from the authors' code).
# The weights source is the one line a user edits: export COVIS_VGGT_WEIGHTS=/path/model.safetensors
# (default: the hub id, downloaded once by huggingface_hub on a user's machine).
model:
  backbone: vggt-1b
  weights: ${oc.env:COVIS_VGGT_WEIGHTS,facebook/VGGT-1B}
  layers: "1-24"
  head: moe
  pair_features: full
  lr: 1.0e-4
  weight_decay: 1.0e-4
