# The README's main job, on a small simulated set (10 episodes per class, 64 x 64 frames), 5 stratified folds
# (every episode is tested once; 14 per fold), as one comparison of two rows on the same folds:
# - fw's best identifier (designed on the 249 set's development draw, not on this set): each stream summed up over
#   the episode (the frozen EfficientNet-Lite0 ImageNet features' change since the scene was set, MFCC statistics,
#   gripper statistics), a logistic regression per stream and one for the change at the end, their probabilities
#   stacked by a logistic regression (`late-stack`). At 2 frames/s of whole frames, the frame rate of the thesis'
#   row, whose features it shares (the 249 set's row reads 5 frames/s in 2 x 2 cells: on this set that gave
#   78.76 +- 5.14 % in 5 x 3 times the fit time, at commit 4cbd2a5);
# - CLUE-AI as the thesis shapes it: the same features into an LSTM with attention, MFCC into a small CNN, the
#   gripper readings into a 1-D CNN, fused late by an MLP.
# The table ends with the paired tests of the two rows: over the 5 folds (Wilcoxon: with 5 pairs p >= 0.0625) and
# over the 70 test episodes (exact McNemar). `fw tune` searches the CLUE-AI row's space below; `explain` draws its
# Grad-CAM (the late-stack row has no gradients to draw).
extends: clue_ai.yaml
name: quickstart
data:
  source: sim-tabletop
  params: {episodes: 70, seed: 0, proportions: uniform, image_size: 64, interpreter: perfect, workers: 2}
streams:
  vision:
    modality: frames
    encoders:
      - {efficientnet-lite0: {fps: 2}}
      - {lstm: {hidden: 128, layers: 1, attention: true, input_dropout: 0.4}}
train: {epochs: 60, lr: 1.0e-3, threads: 2, early_stopping: {patience: 15}}
protocol: {split: kfold, folds: 5, seeds: 1}
explain: {episodes: 1, frames: 4}
search:
  metric: f1_weighted
  direction: maximize
  trials: 20
  pruner: median
  protocol: {split: holdout, seeds: 2}
  params:
    train.lr: {type: float, low: 3.0e-4, high: 3.0e-3, log: true}
    head.mlp.dropout: {type: float, low: 0.0, high: 0.5}
    streams.vision.encoders[1].lstm.hidden: {type: categorical, choices: [64, 128, 256]}
variants:
  "fw's best identifier: a classifier per stream's summary, stacked (late-stack)":
    streams.vision.encoders: [{efficientnet-lite0: {fps: 2}}, {delta: {after_s: 0.5, keep: false}},
                              {pool: {stats: [mean, max, min]}}]
    streams.end:
      modality: frames
      encoders: [{efficientnet-lite0: {fps: 2}}, {delta: {after_s: 0.5, keep: false}}, {pool: {stats: [last]}}]
    streams.audio.encoders: [{mfcc: {hop_ms: 32}}, {pool: {stats: [mean, std, max, min]}}]
    streams.gripper.encoders: [{channels: {names: [opening, force]}},
                               {pool: {stats: [mean, std, min, max, first, last, slope]}}]
    fusion: late-stack
    head: logreg
  "CLUE-AI, the thesis' network (LSTM with attention, MFCC-CNN, gripper CNN, MLP)": {}
