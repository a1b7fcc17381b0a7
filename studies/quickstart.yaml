# The README's main job: until the simulated tabletop data set exists, the LSTM study on the
# real UCI Robot Execution Failures LP1 data (with its search space, for `fw tune`).
extends: uci_lp1_lstm.yaml
name: quickstart
