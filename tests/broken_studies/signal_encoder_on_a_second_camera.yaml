# expect: streams.side.encoders[0]: encoder 'standardize' takes numeric features, but stream 'side' is a 'frames.workspace' stream
# a second camera's frames (KIND.QUALIFIER) are frames to the encoders: a numeric encoder is refused as on frames
extends: base.yaml
streams:
  side: {modality: frames.workspace, encoders: [standardize]}
