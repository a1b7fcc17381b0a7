# Detect, then identify (Algorithm 1) on the 249 set of Table 6.1 (simulator version 7, the realistic interpreter):
# a detector watches every tick (0.1 s) and, at its alarm, fw's best identifier labels the history up to that tick —
# late-stack over per-stream summaries (a logistic regression per stream — the interpreter's predicates, the
# microphone's MFCC, the gripper — their out-of-fold log-probabilities stacked; 98.95 +- 1.05 % offline on seeds 0-1).
# The detectors read the scene interpreter's predicates, the gripper's opening and force (z-scored) and the
# microphone's MFCC (z-scored), each tick's rows summed up as their mean and maximum; each is fitted on the normal
# executions of the train split (safe episodes, anomalous ones up to their onset) and its threshold calibrated on
# held-out safe episodes (4 folds) for 2 % false alarms. Rows: the detectors (the onset classifier learns from the
# anomalous training episodes too; the others from normal executions only); the paired test compares them.
#   fw run studies/online_detect.yaml            (simulates the set on first use, like clue_ai.yaml)
extends: clue_ai.yaml
name: online-detect
streams:
  vision: null   # clue_ai.yaml's frame CNN stream: not here
  symbols:
    modality: symbols
    encoders: [symbolic, {pool: {stats: [mean, max, min, last]}}]
  audio:
    modality: audio
    encoders: [{mfcc: {hop_ms: 32}}, {pool: {stats: [mean, std, max, min]}}]
  gripper:
    modality: gripper
    encoders: [{channels: {names: [opening, force]}}, {pool: {stats: [mean, std, min, max, first, last, slope]}}]
fusion: late-stack
head: logreg
detect:
  detector: onset-classifier
  false_alarms: 0.02
  folds: 4
  streams:
    symbols: {modality: symbols, encoders: [symbolic]}
    gripper: {modality: gripper, encoders: [{channels: {names: [opening, force]}}, standardize]}
    audio: {modality: audio, encoders: [{mfcc: {hop_ms: 32}}, standardize]}
explain: {per_class: false, episodes: 0}
evaluate:
  online: {tick: 0.1, after_onset: [0, 0.5, 1, 2, 3, 5]}
protocol: {split: holdout, test_size: 0.2, seeds: 10}
variants:
  has the anomaly begun? (a classifier of the prefix's running summaries): {}
  HMM monitor (Park et al. 2016): {detect.detector: hmm-monitor}
  nearest normal execution at the same phase: {detect.detector: phase-knn}
  LSTM-VAE (Park et al. 2018): {detect.detector: lstm-vae}
  has the anomaly begun?, the identifier also trained on 3 prefixes of each episode: {train.prefixes: 3}
  has the anomaly begun?, the identifier also trained on each anomaly cut 0.25-2 s after its onset: {train.onset_prefixes: [0.25, 0.5, 1, 2]}
