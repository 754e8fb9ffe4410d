# Table 1, Co-VGGT (Zero-shot), gibson: paper IoU* / AUC 0.50 / 0.31. Run with `validate`.
extends: [pairwise_gibson.yaml, base/zero_shot.yaml]
