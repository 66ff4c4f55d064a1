"""hgloc: image-based camera localization with hourglass networks.

Reproduces and extends *Image-based Localization using Hourglass Networks* (Melekhov,
Ylioinas, Kannala, Rahtu, ICCV 2017 workshops). Submodules are imported on demand so that
``import hgloc.geometry`` and ``import hgloc.metrics`` stay light (no torchvision, no h5py).
"""

__version__ = "0.1.0"
