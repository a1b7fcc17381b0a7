# The README's main job: a small simulated set (10 episodes per class, 64 x 64 frames), camera
# frames and gripper readings fused late, 3 seeds. `fw tune` searches the space below.
extends: sim_base.yaml
name: quickstart
search:
  metric: f1_weighted
  direction: maximize
  trials: 20
  pruner: median
  protocol: {seeds: 2}
  params:
    train.lr: {type: float, low: 3.0e-4, high: 3.0e-3, log: true}
    head.mlp.dropout: {type: float, low: 0.0, high: 0.5}
    streams.vision.encoders[2].gru.hidden: {type: categorical, choices: [32, 64, 128]}
