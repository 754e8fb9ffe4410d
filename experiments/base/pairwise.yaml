# Pairwise task: one labelled pair (S = 2) per sample, batch 32 pairs (paper Sec. 4).
data:
  mode: pairwise
  batch_size: 32
  image_size: 518
  preprocess_mode: square
