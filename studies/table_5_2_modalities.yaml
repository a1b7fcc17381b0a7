# Table 5.2: the LSTM with symbolic vision alone and with the sound classes (sa) and / or the
# gripper symbols (sp) fused in.
extends: saif.yaml
name: table-5-2-modalities
variants:
  sv: {streams.audio: null, streams.gripper: null}
  sv+sa: {streams.gripper: null}
  sv+sp: {streams.audio: null}
  sv+sa+sp: {}
