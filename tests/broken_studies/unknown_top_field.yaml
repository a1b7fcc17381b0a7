# expect: trian: unknown field
# expect: allowed: name, data, streams, fusion, head, detect, decision, vote, train, protocol, search, tracking, explain, robustness, evaluate, multi_label, variants
extends: base.yaml
trian: {epochs: 3}
