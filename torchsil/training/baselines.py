"""The peers stage of training (issue 10): the per-frame peers of :mod:`torchsil.learning.peers`, fitted on the
tracker's own training set.

``fit_peer_models``  ``knn``, ``knn_median``, ``ridge``, ``mlp`` on (z_train, x_train), optionally on a subset
                     of the training rows (the selection split), the validation sequence for ridge's λ and the
                     MLP's early stopping → :class:`PeerFit`

The peers' recipes live in :mod:`torchsil.learning.peers` and are not tuned here; the stage only bounds the
MLP's epochs (``config.peer_mlp_max_epochs``; early stopping on validation as there).
"""
from __future__ import annotations

from dataclasses import dataclass

from torch import Tensor

from torchsil.learning.peers import Peer, fit_peers
from torchsil.training.config import TrainConfig, check_config
from torchsil.training.data import Features

__all__ = ["PeerFit", "fit_peer_models"]


@dataclass(frozen=True)
class PeerFit:
    """The fitted peers ({name: Peer}, table order) and their diagnostics ({name: dict})."""

    peers: dict[str, Peer]
    info: dict[str, dict]

    def best(self, errors: dict[str, float]) -> str:
        """The name of the peer with the smallest of ``errors`` (a dict over at least the peers' names)."""
        return min(self.peers, key=lambda k: errors[k])


def fit_peer_models(config: TrainConfig, features: Features, rows: Tensor | None = None) -> PeerFit:
    """Fit every peer on the training pairs (``rows``: Tensor[N] bool, a subset of them, e.g. the selection split).

    Example (the shared tiny model's features):
        ``fit_peer_models(cfg, features).peers["knn"].predict(features.z_test)`` → x [T_test, m]
    """
    check_config(config)
    f = features
    z, x = f.z_train, f.x_train
    if rows is not None:
        if rows.shape != (z.shape[0],):
            raise ValueError(f"'rows' must be a bool mask of shape [{z.shape[0]}], got {list(rows.shape)}")
        z, x = z[rows.to(z.device)], x[rows.to(x.device)]
    peers, info = fit_peers(z, x, f.z_val, f.x_val, seed=config.seed, mlp_max_epochs=config.peer_mlp_max_epochs)
    info = {k: {kk: vv for kk, vv in v.items() if kk != "curve"} for k, v in info.items()}  # curves stay out
    return PeerFit(peers=peers, info=info)
