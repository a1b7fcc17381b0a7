# expect: head: field required
name: no-head
data: {source: uci-robot-failures}
streams:
  wrench: {modality: wrench}
