# Table 6.4 (and the times of Table 6.5): CLUE-AI with each frame CNN; ResNets with and without the
# final average pool (AP). EfficientNet-Lite0 with the ImageNet weights its wheel ships (frozen); the
# torchvision CNNs trained from scratch with the model (weights: none, frozen: false) at 64 x 64, what a
# CPU machine without torchvision's ImageNet files can afford. With those files (fw says where), the
# thesis' frozen pretrained rows: --set 'streams.vision.encoders[0].*.weights=imagenet' \
#   --set 'streams.vision.encoders[0].*.frozen=true' --set 'streams.vision.encoders[0].*.image_size=224'
# Measured on the 249 set at sim v7, seed 0 only (README): EfficientNet-Lite0 83.87 %, AlexNet from scratch 81.69 %
# (13 min of training), ResNet18 w/ AP from scratch 61.19 % (21 min), ResNet18 w/o AP from scratch 60.43 % (39 min);
# the ResNet101 and VGG16 rows were not run on the 2-core machine.
extends: clue_ai.yaml
name: table-6-4-feature-extractors
variants:
  CLUE-AI w/ ResNet18 w/ AP: {"streams.vision.encoders[0]": {resnet18: {fps: 2, pool: true, weights: none, frozen: false, image_size: 64}}}
  CLUE-AI w/ ResNet18 w/o AP: {"streams.vision.encoders[0]": {resnet18: {fps: 2, pool: false, weights: none, frozen: false, image_size: 64}}, train.epochs: 55}
  CLUE-AI w/ ResNet101 w/ AP: {"streams.vision.encoders[0]": {resnet101: {fps: 2, pool: true, weights: none, frozen: false, image_size: 64}}, train.epochs: 60}
  CLUE-AI w/ ResNet101 w/o AP: {"streams.vision.encoders[0]": {resnet101: {fps: 2, pool: false, weights: none, frozen: false, image_size: 64}}, train.epochs: 60}
  CLUE-AI w/ AlexNet: {"streams.vision.encoders[0]": {alexnet: {fps: 2, weights: none, frozen: false, image_size: 64}}, train.epochs: 55}
  CLUE-AI w/ VGG16: {"streams.vision.encoders[0]": {vgg16: {fps: 2, weights: none, frozen: false, image_size: 64}}, train.epochs: 40}
  CLUE-AI w/ EfficientNet-Lite0 (ImageNet, frozen): {"streams.vision.encoders[0]": {efficientnet-lite0: {fps: 2}}}
