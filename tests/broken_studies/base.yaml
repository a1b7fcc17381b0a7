# not broken: the base the broken files extend
name: base
data: {source: uci-robot-failures, params: {root: ../../../shared/data/uci-robot-execution-failures}}
streams:
  wrench: {modality: wrench, encoders: [standardize]}
head: {lstm: {hidden: 8, layers: 1}}
train: {epochs: 1}
