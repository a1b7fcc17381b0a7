# expect: does not exist
extends: no_such_base.yaml
