"""edm-sfm: Structure-from-Motion for 360° equirectangular cameras."""

__version__ = "0.1.0"
