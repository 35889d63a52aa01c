"""Motion capture in and out: rotations, skeletons, motions, BVH, the DeepMimic clips, pose vectors.

``rotations``  Euler (any order) ⇄ matrix ⇄ quaternion, slerp, heading/tilt split (torch)
``skeleton``   :class:`Skeleton`: names, parents, offsets, channel orders, end sites, up axis
``motion``     :class:`Motion`: root positions + per-joint Euler angles, FK, resampling, looping
``bvh``        :func:`load_bvh`, :func:`save_bvh`, :class:`BVHError`
``deepmimic``  the DeepMimic clips that ``pybullet_data`` ships, as :class:`Motion`
``sources``    motion specs (``path.bvh``, clip names, ``:xN`` loops) → :class:`Motion`
``pose``       :class:`PoseCodec` (Motion + camera azimuth ⇄ pose vectors x) and the error measure (paper eq. 5)
``mirror``     the silhouette's front/back mirror as a linear map on pose vectors (θ → −θ or 180° − θ, + left/right swap)
"""
