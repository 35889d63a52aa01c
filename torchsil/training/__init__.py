"""The training and evaluation pipeline behind ``torchsil train`` / ``train.py``, as stages.

``config``              :class:`TrainConfig` (a help text per field), its flags (:func:`add_config_arguments`,
                        :func:`config_from_args`)
``data``                motions and pose channels, silhouette sets, descriptors
``dynamics_fit``        the dynamics (eq. 2) and the kernel width scales
``observation_fit``     the observation-only RVM (β_z, ν by validation)
``sparsity``            the sparsest-within-tolerance rule of the searches
``selection_data``      the validation windows and held-out training frames every choice is scored on
``joint_problem``       the joint regressor's fits and closed-loop scores, the training pairs built once
``joint_search``        the joint hyperparameter search
``closed_loop_refits``  refits on the tracker's own states, the track-loss floor
``shipping``            the shipped regressor, the default mode and the copy penalty, on the selection data
``hypothesis_stage``    the multiple-hypothesis modes' examples and noise scales
``evaluation``          test errors against the baselines, automatic initialisation, the damping sweep
``report``              report.json, model.pt, plots, the stage timer and :func:`summary_table`
``baselines``           the peers fitted on the training pairs (a stage)
``domain_gap``          appearance copies of the training sequences, real masks, the synthetic-to-real gap report
``pipeline``            :func:`train`: the stages in order
``plots``               the report's pictures (paper figs. 5, 2, 3 and silhouette strips)

The names below are imported lazily (``import torchsil.training`` loads no stage module).
"""
from __future__ import annotations

import importlib

_LAZY = {
    "TrainConfig": "config", "add_config_arguments": "config", "config_from_args": "config",
    "DEFAULT_TRAIN": "config", "DEFAULT_VAL": "config", "DEFAULT_TEST": "config",
    "train": "pipeline", "summary_table": "report", "reference_widths": "dynamics_fit",
}

__all__ = sorted(_LAZY)


def __getattr__(name: str):
    if name in _LAZY:
        value = getattr(importlib.import_module(f"torchsil.training.{_LAZY[name]}"), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'torchsil.training' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
