# expect: head: head 'lstm' takes sequences, but the stream gives a vector
extends: base.yaml
streams:
  wrench: {modality: wrench, encoders: [standardize, pool]}
