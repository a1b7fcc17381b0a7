# LSTM (2 x 128, thesis §5.4.4) on the raw, standardised force/torque sequences of LP1.
extends: uci_base.yaml
name: uci-lp1-lstm
head: {lstm: {hidden: 128, layers: 2}}
