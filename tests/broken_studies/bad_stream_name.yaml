# expect: streams: stream name 'my stream' must be an identifier
extends: base.yaml
streams:
  "my stream": {modality: wrench}
