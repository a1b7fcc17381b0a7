# Base of the studies on the simulated tabletop (fw's embedded default data set): the set is
# generated once (PyBullet, 2 worker processes) and cached under FW_CACHE_DIR by its parameters.
name: sim
data:
  source: sim-tabletop
  params: {episodes: 70, seed: 0, proportions: uniform, image_size: 64, workers: 2}
streams:
  # frames -> 16 x 16 thumbnails -> per-pixel z-score -> GRU: one vector per episode
  vision: {modality: frames, encoders: [{frame-pixels: {size: 16}}, standardize, {gru: {hidden: 64, layers: 1}}]}
  # finger opening, grip force, laser distance -> z-score -> GRU
  gripper: {modality: gripper, encoders: [standardize, {gru: {hidden: 32, layers: 1}}]}
fusion: late-concat
head: {mlp: {hidden: [64], dropout: 0.4}}
decision: episode
train: {epochs: 80, lr: 1.0e-3, batch_size: 8, class_weights: balanced, val_fraction: 0.15,
        early_stopping: {patience: 15}}
protocol: {split: holdout, test_size: 0.2, seeds: 3}
