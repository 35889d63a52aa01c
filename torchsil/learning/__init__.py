"""What is learned (paper §3-4): the dynamical model, the bridge RVM and the sparse kernel regressor.

``dynamics``       :func:`fit_dynamics` + :class:`Dynamics` (eq. 2)
``bridge``         :func:`fit_bridge`: group-sparse RVM by quadratic bridges (fig. 4)
``rvr``            :class:`KernelRVR`: a general Gaussian-kernel RVM regressor on top of the bridge
``regressor``      :class:`SparseKernelRegressor` (eqs. 3-4), relevance vectors as buffers
``regressor_fit``  training pairs (dynamics predictions + jitter) and :func:`fit_regressor`
``peers``          per-frame baselines z → x: kNN, kNN + temporal median, ridge, MLP (:func:`fit_peers`)
``cnn_peer``       a stronger per-frame baseline: a small CNN on the framed silhouette (:func:`fit_cnn_peer`)
``kernels``        the one squared kernel distance (direct and float64-expansion paths) and the folded kernel
``hypothesis_model`` :func:`fit_hypothesis_model`: training examples + score noise scales for multiple hypotheses
"""
