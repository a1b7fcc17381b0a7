# expect: fusion: 'late-concat' fuses vectors, but stream 'wrench' gives a sequence (end its chain with a sequence model such as lstm to pool it)
extends: base.yaml
streams:
  wrench: {modality: wrench, encoders: [standardize]}
  gripper: {modality: gripper, encoders: [standardize, pool]}
fusion: late-concat
head: mlp
