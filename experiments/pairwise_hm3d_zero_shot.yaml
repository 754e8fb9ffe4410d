# Table 1, Co-VGGT (Zero-shot), hm3d: paper IoU* / AUC 0.46 / 0.31. Run with `validate`.
extends: [pairwise_hm3d.yaml, base/zero_shot.yaml]
