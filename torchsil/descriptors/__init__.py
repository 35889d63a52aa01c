"""Silhouette descriptors (paper §2): outline points → shape contexts → soft histogram z.

``contour``         outline points from masks (torch shell over :mod:`torchsil.runtime.outline`)
``shape_context``   log-polar 5 × 12 shape-context histograms
``codebook``        seeded k-means++ centres in torch
``soft_histogram``  Gaussian soft votes into the nearest centres
``descriptor``      :class:`SilhouetteDescriptor` = ShapeContext ∘ SoftHistogram, and :func:`fit_descriptor`
"""
