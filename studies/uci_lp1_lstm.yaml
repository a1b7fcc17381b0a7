# LSTM (2 x 128, thesis §5.4.4) on the raw, standardised force/torque sequences of LP1.
extends: uci_base.yaml
name: uci-lp1-lstm
head: {lstm: {hidden: 128, layers: 2}}
# `fw tune` searches these; each trial runs 3 seeds instead of 10
search:
  metric: f1_weighted
  direction: maximize
  trials: 20
  pruner: median
  protocol: {seeds: 3}
  params:
    train.lr: {type: float, low: 1.0e-4, high: 1.0e-2, log: true}
    head.lstm.hidden: {type: categorical, choices: [32, 64, 128]}
    head.lstm.layers: {type: int, low: 1, high: 2}
    head.lstm.dropout: {type: float, low: 0.0, high: 0.5, when: {head.lstm.layers: 2}}
