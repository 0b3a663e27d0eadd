"""ImageNet's RGB statistics on a 0..1 scale: the input normalisation pretrained backbones
expect, and every model file's default.

They live below both the model file (:mod:`youbotloc.model.io`, which builds a file's network
with :mod:`youbotloc.model.nets`) and the networks (which default to them), so neither imports
the other for them.
"""

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
