# expect: fusion: 2 streams (wrench, gripper) need a fusion; choices: early-window, late-concat
extends: base.yaml
streams:
  wrench: {modality: wrench, encoders: [standardize]}
  gripper: {modality: gripper, encoders: [standardize]}
