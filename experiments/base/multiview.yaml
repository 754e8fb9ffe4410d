# Multiview task: one whole graph (all N views, one backbone pass) per sample.
# Paper batch 32 (Sec. 4) as gradient accumulation: one graph per step, one AdamW step per 32
# graphs (each graph's loss = mean over its pairs, the step = mean over the 32 graphs). A real
# batch of 32 graphs would hold ~32 x 2.2 GB of layer tokens at 518 px (docs/reproduce.md, sec. 2).
data:
  mode: multiview
  batch_size: 1
  image_size: 518
  preprocess_mode: square
trainer:
  accumulate_grad_batches: 32
