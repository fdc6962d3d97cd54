"""Data: the labels table, readers of the raw 7-Scenes and Cambridge layouts and of COLMAP models,
reconstruction of your own scenes, the synthetic renderer, the sample order and the torch Dataset.

The input normalisation lives here, where images become tensors: every image the Dataset hands
to the network is normalised with the statistics the ImageNet-trained backbones expect
(:mod:`c2f.backbone` reads them from here; data never imports the network).
"""

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)
