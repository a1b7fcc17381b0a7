# Base of the UCI Robot Execution Failures studies: force/torque after a detected failure.
# Relative paths are relative to this file: the data lives in ../shared/data beside the project.
name: uci-lp1
data:
  source: uci-robot-failures
  params: {root: ../../shared/data/uci-robot-execution-failures, problems: [lp1]}
streams:
  wrench: {modality: wrench, encoders: [standardize]}
head: {lstm: {hidden: 128, layers: 2}}
decision: episode
# with decision: majority-vote (HMM, CRF rows), every class votes: a UCI recording has one class throughout
vote: all
train: {epochs: 150, lr: 1.0e-3, batch_size: 16, class_weights: balanced, val_fraction: 0.15,
        early_stopping: {patience: 20}}
# the thesis protocol: stratified 80/20 holdout repeated over 10 seeds; repeated recordings
# (same measurements) are kept on one side of every split
protocol: {split: holdout, test_size: 0.2, seeds: 10, groups: auto}
