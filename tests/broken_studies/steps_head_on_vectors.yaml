# expect: head: head 'lstm' takes sequences, but stream 'wrench' gives a vector (its encoders: [standardize, pool]); 'pool' pools the sequence into one vector
extends: base.yaml
streams:
  wrench: {modality: wrench, encoders: [standardize, pool]}
