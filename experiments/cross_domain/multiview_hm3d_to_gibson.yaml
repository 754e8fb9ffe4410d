# Cross-domain transfer, multiview: train and select on HM3D's 90 % train / 10 % val, test on Gibson's val split: paper IoU* / AUC 0.72 / 0.72.
# fit, then score the target: python -m covis_lightning test -c THIS_FILE --ckpt_path RUN/checkpoints/best-epochNNN.ckpt
# Generated from experiments/axes.yaml (axis cross_domain): edit there, then run experiments/generate.py.
extends: [../multiview_hm3d.yaml, ../base/target_gibson.yaml]
data:
  test_split_file: "experiments/splits/gibson_multiview_2026_0.8.json"
