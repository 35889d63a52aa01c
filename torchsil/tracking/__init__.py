"""The tracker (paper §3, §6) and its model file.

``tracker``   :class:`Tracker`: dynamics predict, the regressor corrects; ``step`` with explicit state, ``track``
``model_io``  :func:`save_model`, :func:`load_model` (model.pt, with the training framing)
``quality``   :func:`reprojection_iou`: the tracked pose rendered back against the silhouette it was tracked from
``backend``   :class:`TorchBackend`: the Tracker as ``torchsil track``'s :class:`torchsil.runtime.backend.TrackBackend`
``projection`` the tracked skeleton in the video's pixels, through the reprojection's reframing
``keypoints``  the 12 limb joints on any skeleton, and a track's 2D error against a reference
"""
