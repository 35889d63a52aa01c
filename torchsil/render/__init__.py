"""Silhouettes from motion: the capsule body, the camera, the batched rasteriser, corruptions, training sets.

``body``         capsule body model for any skeleton
``camera``       pinhole camera at azimuth / elevation / distance looking at the body
``silhouettes``  batched capsule rasteriser → masks [B, H, W]
``variation``    seeded body shapes and outfits (clothes, hair, bags) for the body model
``corrupt``      seeded silhouette corruptions (holes, shadows, ragged edges, occluders)
``augment``      seeded training augmentation towards real segmenter masks (blur, morphology, shadows, ...)
``dataset``      (poses, azimuths, silhouettes, outline points) from motions × views, cached by config hash
``framing``      the training framing, measured once on the mean pose rendered as training renders (stored in model.pt)
"""
