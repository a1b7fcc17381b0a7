# expect: head.lstm.hidden: Input should be greater than or equal to 1 (got -3)
extends: base.yaml
head: {lstm: {hidden: -3}}
