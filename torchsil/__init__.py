"""torchsil: 3D human pose tracking from silhouettes (Agarwal & Triggs, ICML 2004) in PyTorch."""
__version__ = "0.1.0"
