# Table 2, Co-VGGT (Zero-shot), hm3d: paper IoU* / AUC 0.36 / 0.30. Run with `validate`.
extends: [multiview_hm3d.yaml, base/zero_shot.yaml]
