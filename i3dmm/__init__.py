"""i3DMM: deep implicit 3D morphable model of human heads (Yenamandra et al., CVPR 2021)."""

__version__ = "0.1.0"
