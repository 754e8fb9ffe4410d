# Supplement: Co-VGGT trained multiview, evaluated on pairwise gibson data. Paper IoU* / AUC 0.77 / 0.59.
# Train with multiview_gibson.yaml, then:
#   python -m covis_lightning test -c experiments/supplement/multiview_on_pairwise_gibson.yaml --ckpt_path MULTIVIEW.ckpt
# data.mode (pairwise here) overrides the mode stored in the checkpoint.
extends: [../pairwise_gibson.yaml]
