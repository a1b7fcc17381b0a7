# expect: data.source: unknown dataset 'uci-robot-failure'; did you mean 'uci-robot-failures'?
extends: base.yaml
data: {source: uci-robot-failure}
