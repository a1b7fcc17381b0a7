# expect: decision: majority-vote needs a head that labels every step; 'mlp' gives one label per episode
extends: base.yaml
streams:
  wrench: {modality: wrench, encoders: [standardize, pool]}
head: mlp
decision: majority-vote
