# expect: trian: unknown field
# expect: allowed: name, data, streams, fusion, head, decision, train, protocol, search, tracking
extends: base.yaml
trian: {epochs: 3}
