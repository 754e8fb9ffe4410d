# Table 1, Co-VGGT (Ours), Gibson: paper IoU* / AUC 0.85 / 0.78.
extends: [base/trainer.yaml, base/co_vggt.yaml, base/pairwise.yaml, base/gibson.yaml]
data:
  split_file: experiments/splits/gibson_pairwise_2026_0.8.json
