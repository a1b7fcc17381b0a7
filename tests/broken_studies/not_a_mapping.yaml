# expect: a study file must be a mapping of fields
- name: x
