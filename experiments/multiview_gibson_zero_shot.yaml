# Table 2, Co-VGGT (Zero-shot), gibson: paper IoU* / AUC 0.37 / 0.30. Run with `validate`.
extends: [multiview_gibson.yaml, base/zero_shot.yaml]
