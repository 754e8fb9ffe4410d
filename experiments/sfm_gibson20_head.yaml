# Supplement "Downstream SfM": the Co-VGGT head that scores the 20 SfM scenes (sfm_gibson20.yaml).
# Benchmark protocol: train / val = the research split minus every graph of the 20 Co-VisiON
# Gibson test base scenes (17 of them sit in the research TRAIN split), test = those 20 scenes
# (all versions and floors). `predict` without a folder scores the test set, so every one of
# the 20 SfM graphs (version 1, floor 0) gets scores. Pairwise: the paper's recommended
# inference for small N (0.85 vs 0.74 IoU*).
extends: [pairwise_gibson.yaml]
data:
  protocol: benchmark
