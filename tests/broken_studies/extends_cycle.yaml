# expect: extends: extends itself through extends_cycle.yaml -> extends_cycle.yaml
extends: extends_cycle.yaml
