# Multiview task: one whole graph (all N views, one backbone pass) per sample.
data:
  mode: multiview
  batch_size: 1
  image_size: 518
  preprocess_mode: square
