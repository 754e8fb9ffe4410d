# Cross-domain transfer, pairwise: train and select on HM3D's 90 % train / 10 % val, test on Gibson's val split: paper IoU* / AUC 0.83 / 0.76.
# fit, then score the target: python -m covis_lightning test -c THIS_FILE --ckpt_path RUN/checkpoints/best-epochNNN.ckpt
# Generated from experiments/axes.yaml (axis cross_domain): edit there, then run experiments/generate.py.
extends: [../pairwise_hm3d.yaml, ../base/target_gibson.yaml]
data:
  test_split_file: "experiments/splits/gibson_pairwise_2026_0.8.json"
