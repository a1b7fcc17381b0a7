# expect: extends: no study file 'no_such_base.yaml' in
extends: no_such_base.yaml
