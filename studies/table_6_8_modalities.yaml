# Table 6.8: CLUE-AI with every subset of the three streams (sv vision, sa audio, sp gripper),
# with and without the self-attention of the vision stream.
# With torchvision's VGG16 file (the thesis' CNN): --set 'streams.vision.encoders[0]={vgg16: {weights: imagenet, fps: 2}}'
# Measured on the 249 set at sim v7, seed 0 only (README; thesis in brackets): sp 23.72 (50.52), sa 48.10 (80.52),
# sv 71.62 (88.70), sv+sp 73.57 (88.72), sv+sa+sp without attention 75.38 (92.33), sv+sa 77.72 (93.51),
# sv+sa+sp 83.87 (94.34): the thesis' order, 10-32 points lower.
extends: clue_ai.yaml
name: table-6-8-modalities
variants:
  sp: {streams.vision: null, streams.audio: null}
  sa: {streams.vision: null, streams.gripper: null}
  sv (attention): {streams.audio: null, streams.gripper: null}
  sv+sp (attention): {streams.audio: null}
  sv+sa (attention): {streams.gripper: null}
  sv+sa+sp (no attention): {"streams.vision.encoders[1].lstm.attention": false}
  sv+sa+sp (attention): {}
