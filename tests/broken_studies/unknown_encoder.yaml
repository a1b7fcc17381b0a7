# expect: streams.wrench.encoders[0]: unknown encoder 'standardise'; did you mean 'standardize'?
extends: base.yaml
streams:
  wrench: {modality: wrench, encoders: [standardise]}
