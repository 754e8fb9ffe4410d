# Table 2, Co-VGGT (Ours), Gibson: paper IoU* / AUC 0.74 / 0.73.
extends: [base/trainer.yaml, base/co_vggt.yaml, base/multiview.yaml, base/gibson.yaml]
data:
  split_file: experiments/splits/gibson_multiview_2026_0.8.json
