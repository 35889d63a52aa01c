"""The training and evaluation pipeline behind ``torchsil train`` / ``train.py``.

``pipeline``  :class:`TrainConfig` and :func:`train`
``plots``     the report's pictures (paper figs. 5, 2, 3 and silhouette strips)
"""
