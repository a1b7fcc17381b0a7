# expect: train.lr: Input should be greater than 0 (got -0.1)
extends: base.yaml
train: {lr: -0.1}
