# Table 6.4 (and the times of Table 6.5): CLUE-AI with each frame CNN; ResNets with and without the
# final average pool (AP). ImageNet weights: torchvision's files for the first six rows (fw says
# where to put them), the package's own for EfficientNet-Lite0. Without the torchvision files, e.g.:
#   fw run studies/table_6_4_feature_extractors.yaml --set 'streams.vision.encoders[0].*.weights=none' \
#     --set 'streams.vision.encoders[0].*.frozen=false' --set 'streams.vision.encoders[0].*.image_size=64'
# trains every CNN from scratch at 64 x 64 (EfficientNet-Lite0 included, then).
extends: clue_ai.yaml
name: table-6-4-feature-extractors
variants:
  CLUE-AI w/ ResNet18 w/ AP: {"streams.vision.encoders[0]": {resnet18: {fps: 2, pool: true}}}
  CLUE-AI w/ ResNet18 w/o AP: {"streams.vision.encoders[0]": {resnet18: {fps: 2, pool: false}}, train.epochs: 55}
  CLUE-AI w/ ResNet101 w/ AP: {"streams.vision.encoders[0]": {resnet101: {fps: 2, pool: true}}, train.epochs: 60}
  CLUE-AI w/ ResNet101 w/o AP: {"streams.vision.encoders[0]": {resnet101: {fps: 2, pool: false}}, train.epochs: 60}
  CLUE-AI w/ AlexNet: {"streams.vision.encoders[0]": {alexnet: {fps: 2}}, train.epochs: 55}
  CLUE-AI w/ VGG16: {"streams.vision.encoders[0]": {vgg16: {fps: 2}}, train.epochs: 40}
  CLUE-AI w/ EfficientNet-Lite0: {"streams.vision.encoders[0]": {efficientnet-lite0: {fps: 2}}}
