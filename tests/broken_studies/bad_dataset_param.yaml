# expect: data.params.problems: unknown problem 'lp9'
extends: base.yaml
data: {source: uci-robot-failures, params: {problems: [lp9]}}
