# Table 2, Co-VGGT (Ours), HM3D: paper IoU* / AUC 0.76 / 0.74.
extends: [base/trainer.yaml, base/co_vggt.yaml, base/multiview.yaml, base/hm3d.yaml]
