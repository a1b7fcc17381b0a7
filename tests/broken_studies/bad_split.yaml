# expect: protocol.split: Input should be 'holdout' or 'kfold' (got 'loo')
extends: base.yaml
protocol: {split: loo}
