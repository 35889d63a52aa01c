"""Simple peers of the tracker: per-frame regressors z → x fitted on the same (z, x) training pairs.

They are the baselines a tracker has to beat off the default data (issue 10). Each is defined once, with its
exact recipe below, and fitted without tuning it down:

``knn``
    Example-based regression on z (Shakhnarovich, Viola & Darrell 2003 style): the k = 5 training examples
    nearest to z in Euclidean distance, weighted by 1 / distance (an exact match takes all the weight).
    Every coordinate of x is the weighted mean of the neighbours' coordinates; the heading is therefore the
    weighted mean of the (cos θ, sin θ) pair in ``x[:, :2]`` (:mod:`torchsil.mocap.pose`), read through atan2
    by the error measure (eq. 5).
``knn_median``
    ``knn``, then a centred 5-frame temporal median of each coordinate of the estimate sequence (the heading
    pair coordinate by coordinate); the sequence ends are padded by repeating the first / last estimate, so
    every output frame is the median of exactly 5 values.
``ridge``
    Linear least squares z → x with an unpenalised bias: W = argmin ||Z̃W - X̃||² + λ||W||² on the centred
    training pairs (Z̃ = Z - mean, X̃ = X - mean), λ = ρ · tr(Z̃ᵀZ̃)/d with ρ on the grid
    ``RIDGE_RHOS`` chosen by the eq.-5 error on the validation set.
``mlp``
    A 2 × 256 ReLU network z → x on standardised inputs and outputs (each coordinate to zero mean, unit
    variance over the training set), mean squared error, Adam (lr 1e-3, batch 256), up to ``max_epochs``
    epochs with early stopping: the eq.-5 validation error is measured after every epoch, training stops
    after ``patience`` epochs without improvement and the best epoch's weights are kept. Seeded (the
    initial weights and the batch order come from ``seed``).

Every peer is an ``nn.Module`` with fixed buffers whose :meth:`Peer.predict` maps a sequence of descriptors
``z [T, d]`` to pose vectors ``x [T, m]`` (the same as ``forward``); device and dtype follow the fitted buffers,
which follow the training data. :func:`fit_peers` fits all four and returns them with their diagnostics.
"""
from __future__ import annotations

import abc
import copy
import math

import torch
from torch import Tensor, nn

from torchsil._checks import check_param, check_shape, check_tensor
from torchsil.mocap.pose import angle_error

__all__ = ["Peer", "KNNPeer", "RidgePeer", "MLPPeer", "fit_knn", "fit_ridge", "fit_mlp", "fit_peers",
           "temporal_median", "PEER_NAMES", "RIDGE_RHOS"]

#: the peers :func:`fit_peers` fits, in table order
PEER_NAMES = ("knn", "knn_median", "ridge", "mlp")
#: ridge strength grid, relative to the mean eigenvalue tr(Z̃ᵀZ̃)/d of the centred training Gram matrix
RIDGE_RHOS = (1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0, 10.0)


def _check_pairs(z: Tensor, x: Tensor, zname: str, xname: str) -> dict:
    b = check_shape(z, zname, ["N", "d"])
    b.update(check_shape(x, xname, [b["N"], "m"]))
    for name, t in ((zname, z), (xname, x)):
        if not t.is_floating_point():
            raise TypeError(f"'{name}' must be a floating tensor, got {t.dtype} instead")
    if b["N"] < 1:
        raise ValueError(f"'{zname}' must hold at least one example, got none")
    return b


def temporal_median(x: Tensor, window: int = 5) -> Tensor:
    """Centred running median of each column of ``x`` over ``window`` frames, ends padded by repetition.

    Args:
        x: Tensor[T, m], a sequence of estimates.
        window: an odd number of frames (1: no filtering).

    Returns:
        Tensor[T, m]: out[t, i] = median(x[clip(t - w//2 .. t + w//2), i]) with indices clipped to [0, T-1].

    Example:
        >>> temporal_median(torch.tensor([[0.0], [9.0], [1.0], [2.0]]), 3).flatten().tolist()
        [0.0, 1.0, 2.0, 2.0]
    """
    check_tensor(x, "x")
    check_shape(x, "x", ["T", "m"])
    check_param("window", window, kind=int, low=1)
    if window % 2 == 0:
        raise ValueError(f"The 'window' parameter must be odd (a centred median), got {window} instead")
    h = window // 2
    if h == 0 or x.shape[0] == 0:
        return x.clone()
    padded = torch.cat([x[:1].expand(h, -1), x, x[-1:].expand(h, -1)])  # [T + 2h, m]
    return padded.unfold(0, window, 1).median(dim=-1).values  # [T, m]


class Peer(nn.Module, abc.ABC):
    """A fitted per-frame regressor z → x (see the module docstring for the recipes); subclasses give
    ``obs_dim`` and ``_predict``."""

    name: str = "peer"

    def predict(self, z: Tensor) -> Tensor:
        """Pose estimates for a descriptor sequence: z [T, d] → x [T, m] (in the buffers' dtype and device)."""
        check_tensor(z, "z")
        check_shape(z, "z", ["T", self.obs_dim])
        with torch.no_grad():
            return self._predict(z)

    def forward(self, z: Tensor) -> Tensor:
        return self.predict(z)

    @property
    @abc.abstractmethod
    def obs_dim(self) -> int:
        """d: the length of a descriptor."""

    @abc.abstractmethod
    def _predict(self, z: Tensor) -> Tensor:
        """The estimates for a checked z [T, d], without gradients."""


class KNNPeer(Peer):
    """k-nearest-neighbour regression on z with inverse-distance weights, optionally median-filtered in time.

    Args:
        z_k: Tensor[N, d] training descriptors; x_k: Tensor[N, m] their poses.
        k: neighbours per query (at most N).
        median_window: odd frame count of the temporal median applied to the estimate sequence (1: none).
        chunk: queries per distance block (bounds memory at chunk × N).
    """

    def __init__(self, z_k: Tensor, x_k: Tensor, k: int = 5, median_window: int = 1, chunk: int = 1024):
        super().__init__()
        b = _check_pairs(z_k, x_k, "z_k", "x_k")
        self.k = int(check_param("k", k, kind=int, low=1, high=b["N"]))
        self.median_window = int(check_param("median_window", median_window, kind=int, low=1))
        if self.median_window % 2 == 0:
            raise ValueError(f"The 'median_window' parameter must be odd, got {median_window} instead")
        self.chunk = int(check_param("chunk", chunk, kind=int, low=1))
        self.register_buffer("z_k", z_k.detach().clone())
        self.register_buffer("x_k", x_k.detach().to(z_k.dtype).clone())
        self.name = "knn" if self.median_window == 1 else "knn_median"

    @property
    def obs_dim(self) -> int:
        return int(self.z_k.shape[1])

    def neighbours(self, z: Tensor) -> tuple[Tensor, Tensor]:
        """The k nearest training examples of each query: (indices Tensor[T, k] long, distances Tensor[T, k]),
        nearest first."""
        check_shape(z, "z", ["T", self.obs_dim])
        z = z.to(self.z_k)
        idx, dist = [], []
        for s in range(0, z.shape[0], self.chunk):
            d = torch.cdist(z[s: s + self.chunk], self.z_k)  # [c, N]
            dk, ik = torch.topk(d, self.k, dim=1, largest=False)
            idx.append(ik)
            dist.append(dk)
        if not idx:
            return z.new_zeros(0, self.k, dtype=torch.long), z.new_zeros(0, self.k)
        return torch.cat(idx), torch.cat(dist)

    def _predict(self, z: Tensor) -> Tensor:
        idx, dist = self.neighbours(z)
        exact = dist <= 1e-12 * (1.0 + dist[:, -1:])  # an exact match takes all the weight (the limit of 1/d)
        w = torch.where(exact.any(1, keepdim=True), exact.to(dist), 1.0 / dist.clamp_min(1e-300))  # [T, k]
        w = w / w.sum(1, keepdim=True)
        x = (w[:, :, None] * self.x_k[idx]).sum(1)  # [T, m]
        return temporal_median(x, self.median_window)


class RidgePeer(Peer):
    """x = (z - z_mean) W + x_mean: the linear peer (``W`` [d, m] fitted by :func:`fit_ridge`)."""

    name = "ridge"

    def __init__(self, W: Tensor, z_mean: Tensor, x_mean: Tensor, lam: float):
        super().__init__()
        b = check_shape(W, "W", ["d", "m"])
        check_shape(z_mean, "z_mean", [b["d"]])
        check_shape(x_mean, "x_mean", [b["m"]])
        self.lam = float(lam)
        self.register_buffer("W", W.detach().clone())
        self.register_buffer("z_mean", z_mean.detach().to(W).clone())
        self.register_buffer("x_mean", x_mean.detach().to(W).clone())

    @property
    def obs_dim(self) -> int:
        return int(self.W.shape[0])

    def _predict(self, z: Tensor) -> Tensor:
        return (z.to(self.W) - self.z_mean) @ self.W + self.x_mean


class MLPPeer(Peer):
    """x = x_mean + x_std · net((z - z_mean) / z_std), ``net`` a 2 × hidden ReLU network."""

    name = "mlp"

    def __init__(self, net: nn.Sequential, z_mean: Tensor, z_std: Tensor, x_mean: Tensor, x_std: Tensor):
        super().__init__()
        d, m = net[0].in_features, net[-1].out_features
        for name, t, n in (("z_mean", z_mean, d), ("z_std", z_std, d), ("x_mean", x_mean, m), ("x_std", x_std, m)):
            check_shape(t, name, [n])
        self.net = net
        ref = net[0].weight
        for name, t in (("z_mean", z_mean), ("z_std", z_std), ("x_mean", x_mean), ("x_std", x_std)):
            self.register_buffer(name, t.detach().to(ref).clone())

    @property
    def obs_dim(self) -> int:
        return int(self.net[0].in_features)

    def _predict(self, z: Tensor) -> Tensor:
        zn = (z.to(self.z_mean) - self.z_mean) / self.z_std
        return self.x_mean + self.x_std * self.net(zn)


# ---------------------------------------------------------------------- fits
def fit_knn(z_train: Tensor, x_train: Tensor, *, k: int = 5, median_window: int = 1) -> tuple[KNNPeer, dict]:
    """The ``knn`` (``median_window=1``) or ``knn_median`` (``median_window=5``) peer: nothing to fit but the
    stored examples.

    Example:
        >>> z = torch.arange(6.0)[:, None]; x = 2 * z
        >>> peer, _ = fit_knn(z, x, k=1)
        >>> peer.predict(torch.tensor([[2.2]])).item()
        4.0
    """
    _check_pairs(z_train, x_train, "z_train", "x_train")
    peer = KNNPeer(z_train, x_train, k=k, median_window=median_window)
    return peer, {"k": peer.k, "median_window": peer.median_window, "n_examples": int(z_train.shape[0])}


def ridge_solve(z: Tensor, x: Tensor, lam: float) -> tuple[Tensor, Tensor, Tensor]:
    """The ridge solution on centred data: W = (Z̃ᵀZ̃ + λI)⁻¹ Z̃ᵀX̃ (in float64), with the means.

    Returns:
        W Tensor[d, m], z_mean Tensor[d], x_mean Tensor[m] (in z's dtype).
    """
    _check_pairs(z, x, "z", "x")
    check_param("lam", lam, low=0.0)
    z64, x64 = z.double(), x.to(z).double()
    zm, xm = z64.mean(0), x64.mean(0)
    zc, xc = z64 - zm, x64 - xm
    G = zc.T @ zc + lam * torch.eye(z.shape[1], dtype=torch.float64, device=z.device)
    W = torch.linalg.solve(G, zc.T @ xc)
    return W.to(z.dtype), zm.to(z.dtype), xm.to(z.dtype)


def fit_ridge(z_train: Tensor, x_train: Tensor, z_val: Tensor, x_val: Tensor, *,
              rhos=RIDGE_RHOS) -> tuple[RidgePeer, dict]:
    """The ``ridge`` peer: λ = ρ · tr(Z̃ᵀZ̃)/d, ρ from ``rhos`` by the eq.-5 error on (z_val, x_val).

    Returns:
        the peer and {"lam", "rho", "table": [(rho, val_error_deg)]}.
    """
    b = _check_pairs(z_train, x_train, "z_train", "x_train")
    check_shape(z_val, "z_val", ["V", b["d"]])
    check_shape(x_val, "x_val", [z_val.shape[0], b["m"]])
    if not rhos:
        raise ValueError("'rhos' must hold at least one ridge strength, got none")
    zc = z_train.double() - z_train.double().mean(0)
    scale = float(zc.pow(2).sum()) / b["d"]
    table, best = [], None
    for rho in rhos:
        check_param("rhos", rho, low=0.0)
        lam = rho * scale
        peer = RidgePeer(*ridge_solve(z_train, x_train, lam), lam=lam)
        err = angle_error(peer.predict(z_val), x_val.to(peer.W))
        table.append((float(rho), round(err, 4)))
        if best is None or err < best[0]:
            best = (err, rho, peer)
    return best[2], {"lam": best[2].lam, "rho": float(best[1]), "val_error_deg": best[0], "table": table}


def fit_mlp(z_train: Tensor, x_train: Tensor, z_val: Tensor, x_val: Tensor, *, seed: int = 0, hidden: int = 256,
            lr: float = 1e-3, batch_size: int = 256, max_epochs: int = 300, patience: int = 20,
            weight_decay: float = 0.0) -> tuple[MLPPeer, dict]:
    """The ``mlp`` peer (recipe in the module docstring), trained in z_train's dtype on its device.

    Returns:
        the peer (best validation epoch) and {"epochs", "best_epoch", "val_error_deg", "curve"}.
    """
    b = _check_pairs(z_train, x_train, "z_train", "x_train")
    check_shape(z_val, "z_val", ["V", b["d"]])
    check_shape(x_val, "x_val", [z_val.shape[0], b["m"]])
    check_param("seed", seed, kind=int)
    check_param("hidden", hidden, kind=int, low=1)
    check_param("lr", lr, low=0.0, low_open=True)
    check_param("batch_size", batch_size, kind=int, low=1)
    check_param("max_epochs", max_epochs, kind=int, low=1)
    check_param("patience", patience, kind=int, low=1)
    check_param("weight_decay", weight_decay, low=0.0)
    dt, dev = z_train.dtype, z_train.device
    x_train = x_train.to(z_train)
    z_mean, z_std = z_train.mean(0), z_train.std(0).clamp_min(1e-8)
    x_mean, x_std = x_train.mean(0), x_train.std(0).clamp_min(1e-8)
    zn, xn = (z_train - z_mean) / z_std, (x_train - x_mean) / x_std
    g = torch.Generator().manual_seed(seed)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        net = nn.Sequential(nn.Linear(b["d"], hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                            nn.Linear(hidden, b["m"])).to(device=dev, dtype=dt)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    peer = MLPPeer(net, z_mean, z_std, x_mean, x_std)
    x_val = x_val.to(z_train)
    best_err, best_state, best_epoch, curve = math.inf, copy.deepcopy(net.state_dict()), 0, []
    N = zn.shape[0]
    for epoch in range(1, max_epochs + 1):
        net.train()
        order = torch.randperm(N, generator=g).to(dev)
        for s in range(0, N, batch_size):
            i = order[s: s + batch_size]
            loss = (net(zn[i]) - xn[i]).pow(2).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        net.eval()
        err = angle_error(peer.predict(z_val), x_val)
        curve.append(round(err, 4))
        if err < best_err:
            best_err, best_state, best_epoch = err, copy.deepcopy(net.state_dict()), epoch
        elif epoch - best_epoch >= patience:
            break
    net.load_state_dict(best_state)
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return peer, {"epochs": len(curve), "best_epoch": best_epoch, "val_error_deg": best_err, "curve": curve}


def fit_peers(z_train: Tensor, x_train: Tensor, z_val: Tensor, x_val: Tensor, *, seed: int = 0,
              names=PEER_NAMES, mlp_max_epochs: int = 300) -> tuple[dict[str, Peer], dict[str, dict]]:
    """Fit the peers named in ``names`` (default all of :data:`PEER_NAMES`) on one training set.

    Args:
        z_train: Tensor[N, d], x_train: Tensor[N, m]: the training pairs (every view of every training frame).
        z_val: Tensor[V, d], x_val: Tensor[V, m]: the validation sequence (ridge's λ, the MLP's early stopping).
        seed: the MLP's seed.
        mlp_max_epochs: the MLP's epoch cap (:func:`fit_mlp`'s ``max_epochs``; early stopping as there).

    Returns:
        {name: peer} and {name: diagnostics}.

    Example:
        >>> z = torch.linspace(0, 1, 40)[:, None].double(); x = torch.cat([z, z ** 2, z], 1)
        >>> peers, info = fit_peers(z, x, z, x, names=("knn", "ridge"))
        >>> sorted(peers), peers["knn"].predict(z[:3]).shape
        (['knn', 'ridge'], torch.Size([3, 3]))
    """
    unknown = [n for n in names if n not in PEER_NAMES]
    if unknown:
        raise ValueError(f"'names' holds unknown peers {unknown}; expected some of {list(PEER_NAMES)}")
    _check_pairs(z_train, x_train, "z_train", "x_train")
    peers, info = {}, {}
    for n in names:
        if n == "knn":
            peers[n], info[n] = fit_knn(z_train, x_train, k=5)
        elif n == "knn_median":
            peers[n], info[n] = fit_knn(z_train, x_train, k=5, median_window=5)
        elif n == "ridge":
            peers[n], info[n] = fit_ridge(z_train, x_train, z_val, x_val)
        else:
            peers[n], info[n] = fit_mlp(z_train, x_train, z_val, x_val, seed=seed, max_epochs=mlp_max_epochs)
    return peers, info
