# Table 1, Co-VGGT (Ours), HM3D: paper IoU* / AUC 0.84 / 0.78.
extends: [base/trainer.yaml, base/co_vggt.yaml, base/pairwise.yaml, base/hm3d.yaml]
