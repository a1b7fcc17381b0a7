# expect: streams.wrench.encoders[0]: encoder 'frame-pixels' takes frames streams, but stream 'wrench' is a 'wrench' stream
# an encoder that names the modalities it reads (frame-pixels: frames) is refused on any other, numeric ones too
extends: base.yaml
streams:
  wrench: {modality: wrench, encoders: [frame-pixels, standardize]}
