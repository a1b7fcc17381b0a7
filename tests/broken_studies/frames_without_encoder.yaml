# expect: streams.camera: a 'frames' stream is not numeric and needs at least one encoder
extends: base.yaml
streams:
  camera: {modality: frames}
