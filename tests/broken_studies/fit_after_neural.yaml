# expect: encoder 'pool' takes sequence input, but the encoder before it gives a vector
extends: base.yaml
streams:
  wrench: {modality: wrench, encoders: [lstm, pool]}
head: mlp
