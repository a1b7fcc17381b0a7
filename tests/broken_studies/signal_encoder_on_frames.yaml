# expect: streams.camera.encoders[0]: encoder 'standardize' takes numeric features, but stream 'camera' is a 'frames' stream
extends: base.yaml
streams:
  camera: {modality: frames, encoders: [standardize]}
