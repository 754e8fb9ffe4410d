# Supplement: Co-VGGT trained multiview, evaluated on pairwise hm3d data. Paper IoU* / AUC 0.77 / 0.58.
# Train with multiview_hm3d.yaml, then:
#   python -m covis_lightning test -c experiments/supplement/multiview_on_pairwise_hm3d.yaml --ckpt_path MULTIVIEW.ckpt
# data.mode (pairwise here) overrides the mode stored in the checkpoint.
extends: [../pairwise_hm3d.yaml]
