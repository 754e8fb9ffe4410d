# Trainer settings shared by every paper run (paper Sec. 4: 50 epochs, best val AUC kept).
trainer:
  max_epochs: 50
  log_every_n_steps: 20
