# Detect, then identify (Algorithm 1) on the 249 set of Table 6.1 (simulator version 7, the realistic interpreter):
# a detector watches every tick (0.1 s) and, at its alarm, an identifier labels the history up to that tick.
# The identifier: late-stack over per-stream summaries (a logistic regression per stream — the interpreter's
# predicates, the microphone's MFCC, the gripper — their out-of-fold log-probabilities stacked), trained on the
# training episodes and on each anomalous one cut 0.1-3 s after its onset (the histories a detector hands it), with
# the classes' own shares (no class weights: where an early history cannot tell two classes apart — an object a
# hand has just lifted is moved, LOC, or taken away, DIS — it names the more frequent one).
# The detectors read the scene interpreter's predicates, the gripper's opening and force (z-scored) and the
# microphone's MFCC (z-scored), each tick's rows summed up as their mean and maximum; each is fitted on the train
# split (the onset classifier on every episode, with its onset; the others on normal executions: safe episodes,
# anomalous ones up to their onset) and its threshold calibrated on held-out safe episodes (4 folds) for 2 % false
# alarms. Rows: every detector with two identifiers (the one above, and late-stack as fw's offline comparisons
# train it: on whole episodes, balanced class weights); the paired test compares them.
#   fw run studies/online_detect.yaml --rows "has the anomaly begun?"   (the detector README quotes; the set is
#   simulated on first use, like clue_ai.yaml)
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
fusion: {late-stack: {class_weight: false}}
head: {logreg: {class_weight: false}}
train: {onset_prefixes: [0.1, 0.2, 0.3, 0.4, 0.5, 0.75, 1, 1.5, 2, 3]}
detect:
  # smooth: the score is the mean log-odds of the last 6 ticks (0.6 s): a noisy tick of a safe execution no longer
  # sets the threshold
  detector: {onset-classifier: {smooth: 6}}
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
  has the anomaly begun? (a classifier of the prefix's running summaries), identifier trained on cuts after each onset: {}
  has the anomaly begun?, identifier trained on whole episodes: &whole
    {train.onset_prefixes: [], fusion: late-stack, head: logreg}
  HMM monitor (Park et al. 2016), identifier trained on cuts after each onset: {detect.detector: hmm-monitor}
  HMM monitor, identifier trained on whole episodes: {<<: *whole, detect.detector: hmm-monitor}
  nearest normal execution at the same phase, identifier trained on cuts after each onset: {detect.detector: phase-knn}
  nearest normal execution, identifier trained on whole episodes: {<<: *whole, detect.detector: phase-knn}
  LSTM-VAE (Park et al. 2018), identifier trained on cuts after each onset: {detect.detector: lstm-vae}
  LSTM-VAE, identifier trained on whole episodes: {<<: *whole, detect.detector: lstm-vae}
  the identifier's own probabilities (fw's first rule), identifier trained on cuts after each onset: {detect: {detector: probability-rule}}
  the identifier's own probabilities, identifier trained on whole episodes: {<<: *whole, detect: {detector: probability-rule}}
