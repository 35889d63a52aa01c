"""The hypothesis stage of training: the offline / online modes' training examples and the scores' noise scales
(:func:`~torchsil.learning.hypothesis_model.fit_hypothesis_model`), on the selection split's rows for the
selection (:mod:`~torchsil.training.shipping`: no held-out frame may be an example), on all rows for the shipped
tracker.

``hypothesis_stage``  the training examples with a silhouette (and their rendered mirrors), the validation
                      sequence's noise scales, π_d floored by the training runs → :class:`HypothesisFit`
"""
from __future__ import annotations

from typing import NamedTuple

from torch import Tensor

from torchsil.learning.hypothesis_model import HypothesisModel, fit_hypothesis_model
from torchsil.mocap.pose import PoseCodec
from torchsil.training.config import TrainConfig
from torchsil.training.data import Features
from torchsil.training.dynamics_fit import DynamicsFit
from torchsil.training.selection_data import training_runs

__all__ = ["HypothesisFit", "hypothesis_stage"]


class HypothesisFit(NamedTuple):
    """The hypothesis model and :func:`~torchsil.learning.hypothesis_model.fit_hypothesis_model`'s diagnostics."""

    model: HypothesisModel
    info: dict


def hypothesis_stage(config: TrainConfig, features: Features, empty: Tensor, codec: PoseCodec, dynamics: DynamicsFit,
                     rows: Tensor | None = None, mirrors=None) -> HypothesisFit:
    """The hypothesis model (:func:`~torchsil.learning.hypothesis_model.fit_hypothesis_model`) on the training
    examples that have a silhouette (``~empty``, Tensor[N] bool over the training rows), restricted to ``rows``
    (the selection split's ``fit_rows``: no held-out frame may be an example) when given; with ``mirrors``
    (:class:`~torchsil.training.data.MirrorFeatures`, row for row) their rendered mirrors too (rows whose mirror has
    a silhouette); noise scales measured on the validation sequence; π_d floored by the dynamics' residual on the
    training runs (:func:`~torchsil.training.selection_data.training_runs`, cut at ``rows``)."""
    keep = ~empty.to(features.z_train.device)
    if rows is not None:
        keep = keep & rows.to(keep.device)
    mirrored = None
    if mirrors is not None:
        keep = keep & ~mirrors.empty.to(keep.device)
        mirrored = (mirrors.z[keep], mirrors.x[keep])
    model, info = fit_hypothesis_model(features.z_train[keep], features.x_train[keep], features.z_val,
                                       features.x_val, codec, dynamics.dynamics,
                                       max_examples=config.hypothesis_examples or None, seed=config.seed,
                                       mirrored=mirrored, x_train_seqs=training_runs(features, rows))
    return HypothesisFit(model, info)
