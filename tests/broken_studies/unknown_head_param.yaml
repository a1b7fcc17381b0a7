# expect: head.lstm.hiden: unknown field (got 8); allowed: hidden, layers, dropout, bidirectional
extends: base.yaml
head: {lstm: {hiden: 8}}
