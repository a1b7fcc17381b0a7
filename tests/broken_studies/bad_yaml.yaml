# expect: is not valid YAML at line 5
name: x
streams:
  a: {modality: wrench
head: lstm
