# Cross-domain transfer, multiview: train and select on Gibson's own split, test on HM3D's val split (seeded 90/10): paper IoU* / AUC 0.72 / 0.71.
# fit, then score the target: python -m covis_lightning test -c THIS_FILE --ckpt_path RUN/checkpoints/best-epochNNN.ckpt
# Generated from experiments/axes.yaml (axis cross_domain): edit there, then run experiments/generate.py.
extends: [../multiview_gibson.yaml, ../base/target_hm3d.yaml]
