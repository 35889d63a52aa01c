"""The sparse kernel correction model (paper §4.2, eqs. 3-4).

    x_t = C x_hat_t + sum_k d_k phi_k(x_hat_t, z_t) + L z_t + bias     (eq. 3, plus a linear-in-z part and an intercept)
    phi_k(x, z) = K_x(x, x_k) K_z(z, z_k),  K_x = exp(-beta_x ||x - x_k||^2),  K_z = exp(-beta_z ||z - z_k||^2)  (eq. 4)

The relevance vectors (x_k, z_k) are training examples kept by the bridge trainer (``regressor_fit.py``). The
linear term ``L z`` (zero unless fitted with ``linear_z``) is the mixed linear + kernel basis of Agarwal & Triggs'
CVPR 2004 regressor: it carries the part of the map that is smooth in z, so fewer kernels are needed for the rest.
"""
from __future__ import annotations

from typing import Mapping

import torch
from torch import Tensor, nn

from torchsil._checks import check_shape
from torchsil.learning.kernels import squared_distances

__all__ = ["SparseKernelRegressor", "kernel_activity", "kernel_log_activity"]


def kernel_log_activity(x_hat: Tensor, z: Tensor, x_k: Tensor, z_k: Tensor, beta_x: Tensor, beta_z: Tensor,
                        observation_only: bool = False) -> Tensor:
    """log phi_k(x_hat, z) of paper eq. 4: ``-(beta_x ||x_hat - x_k||^2 + beta_z ||z - z_k||^2)``.

    Args:
        x_hat: predicted states. z: observations. x_k, z_k: the basis centres.
        beta_x: x-kernel width, a scalar or per-dimension weights [m] (``sum_i beta_i (x_i - x_k,i)^2``).
        beta_z: z-kernel width, a scalar.
        observation_only: K_x == 1 (x_hat and beta_x are ignored).

    Shape:
        x_hat [B, m], z [B, d], x_k [p, m], z_k [p, d], beta_x [] or [m], beta_z [] -> [B, p].
    """
    d = check_shape(z, "z", ["B", "d"])["d"]
    dims = check_shape(z_k, "z_k", ["p", d])
    if not observation_only:
        m = check_shape(x_hat, "x_hat", [z.shape[0], "m"])["m"]
        check_shape(x_k, "x_k", [dims["p"], m])
    dz = squared_distances(z, z_k)  # [B, p]
    if observation_only:
        return -beta_z * dz
    w = beta_x.sqrt()  # [] or [m]
    dx = squared_distances(x_hat * w, x_k * w)  # [B, p] weighted distance
    return -(dx + beta_z * dz)


def kernel_activity(x_hat: Tensor, z: Tensor, x_k: Tensor, z_k: Tensor, beta_x: Tensor, beta_z: Tensor,
                    observation_only: bool = False) -> Tensor:
    """The basis activations phi_k(x_hat, z) of paper eq. 4, in [0, 1]: ``exp`` of :func:`kernel_log_activity`.

    Shape:
        x_hat [B, m], z [B, d], x_k [p, m], z_k [p, d], beta_x [] or [m], beta_z [] -> [B, p].
    """
    return torch.exp(kernel_log_activity(x_hat, z, x_k, z_k, beta_x, beta_z, observation_only))


def kernel_basis(log_phi: Tensor, normalise: bool) -> Tensor:
    """The regression basis from log-activations: phi itself (paper eq. 3), or phi / sum_k phi (normalised).

    Normalised kernels (a normalised RBF network) never all fall silent: far from the training data the nearest
    relevance vectors still carry the estimate, instead of x collapsing to C x_hat (paper fig. 2's failure).
    """
    return torch.softmax(log_phi, dim=-1) if normalise else torch.exp(log_phi)


class SparseKernelRegressor(nn.Module):
    """State + observation kernel regression ``x = C x_hat + D phi(x_hat, z) + L z + bias`` (paper eqs. 3-4).

    All parameters are buffers, fixed after :func:`torchsil.learning.regressor_fit.fit_regressor`.

    Args:
        x_k: [p, m] relevance-vector states. z_k: [p, d] relevance-vector observations.
        D: [m, p] kernel weights. C: [m, m] the direct dynamics term (learned full, or s*I; zeros when
            observation_only). bias: [m]. beta_x: scalar or [m] (per-dimension weights). beta_z: scalar.
        observation_only: the paper's pure observation regressor (C = 0, K_x == 1): forward ignores x_hat.
        normalise: regress on phi / sum_k phi instead of phi (see :func:`kernel_basis`); activity stays phi.
        L: [m, d] weights of the linear observation term (``None``: zeros, the paper's eq. 3 alone).

    Shape:
        forward: x_hat [B, m], z [B, d] -> (x [B, m], activity [B, p]).

    Example:
        >>> reg = SparseKernelRegressor(torch.zeros(1, 2), torch.zeros(1, 3), torch.ones(2, 1),
        ...                             torch.eye(2), torch.zeros(2), torch.tensor(1.0), torch.tensor(1.0))
        >>> x, act = reg(torch.zeros(1, 2), torch.zeros(1, 3))
        >>> x, act
        (tensor([[1., 1.]]), tensor([[1.]]))
    """

    x_k: Tensor
    z_k: Tensor
    D: Tensor
    C: Tensor
    bias: Tensor
    beta_x: Tensor
    beta_z: Tensor
    L: Tensor

    def __init__(self, x_k: Tensor, z_k: Tensor, D: Tensor, C: Tensor, bias: Tensor, beta_x: Tensor | float,
                 beta_z: Tensor | float, observation_only: bool = False, normalise: bool = False,
                 L: Tensor | None = None):
        super().__init__()
        dims = check_shape(x_k, "x_k", ["p", "m"])
        dims.update(check_shape(z_k, "z_k", [dims["p"], "d"]))
        check_shape(D, "D", [dims["m"], dims["p"]])
        check_shape(C, "C", [dims["m"], dims["m"]])
        check_shape(bias, "bias", [dims["m"]])
        dtype, device = x_k.dtype, x_k.device
        if L is None:
            L = torch.zeros(dims["m"], dims["d"], dtype=dtype, device=device)
        check_shape(L, "L", [dims["m"], dims["d"]])
        if not x_k.is_floating_point():
            raise TypeError(f"'x_k' must be floating point, got {x_k.dtype} instead")
        beta_x = torch.as_tensor(beta_x, dtype=dtype, device=device)
        beta_z = torch.as_tensor(beta_z, dtype=dtype, device=device)
        if beta_x.ndim == 1:
            check_shape(beta_x, "beta_x", [dims["m"]])
        elif beta_x.ndim != 0:
            raise ValueError(f"'beta_x' must be a scalar or have shape [{dims['m']}], got {list(beta_x.shape)} instead")
        if beta_z.ndim != 0:
            raise ValueError(f"'beta_z' must be a scalar, got shape {list(beta_z.shape)} instead")
        if bool((beta_x < 0).any()) or bool(beta_z < 0):
            raise ValueError("'beta_x' and 'beta_z' must be >= 0")
        self.observation_only = bool(observation_only)
        self.normalise = bool(normalise)
        for name, t in (("x_k", x_k), ("z_k", z_k), ("D", D), ("C", C), ("bias", bias), ("beta_x", beta_x),
                        ("beta_z", beta_z), ("L", L)):
            self.register_buffer(name, t.detach().to(dtype=dtype, device=device).clone())
        if self.observation_only:
            self.C.zero_()

    @property
    def uses_linear_z(self) -> bool:
        """Whether the linear observation term L z is non-zero."""
        return bool((self.L != 0).any())

    @property
    def num_relevance(self) -> int:
        """p, the number of relevance vectors (basis functions) kept."""
        return self.x_k.shape[0]

    @property
    def state_dim(self) -> int:
        """m."""
        return self.x_k.shape[1]

    @property
    def obs_dim(self) -> int:
        """d."""
        return self.z_k.shape[1]

    def forward(self, x_hat: Tensor, z: Tensor) -> tuple[Tensor, Tensor]:
        """Corrected state and kernel activity (paper eqs. 3-4).

        Args:
            x_hat: the dynamics prediction (ignored when observation_only, but still [B, m]).
            z: the silhouette descriptor.

        Returns:
            x = C x_hat + D phi + L z + bias, and activity = phi (for track-loss detection, paper fig. 2).

        Shape:
            x_hat [B, m], z [B, d] -> x [B, m], activity [B, p].
        """
        b = check_shape(x_hat, "x_hat", ["B", self.state_dim])["B"]
        check_shape(z, "z", [b, self.obs_dim])
        for name, t in (("x_hat", x_hat), ("z", z)):
            if t.dtype != self.D.dtype:
                raise TypeError(f"'{name}' must have the model's dtype {self.D.dtype}, got {t.dtype} instead")
        log_phi = kernel_log_activity(x_hat, z, self.x_k, self.z_k, self.beta_x, self.beta_z,
                                      self.observation_only)  # [B, p]
        basis = kernel_basis(log_phi, self.normalise)
        phi = torch.exp(log_phi) if self.normalise else basis
        x = basis @ self.D.T + z @ self.L.T + self.bias
        if not self.observation_only:
            x = x + x_hat @ self.C.T
        return x, phi

    def get_extra_state(self) -> dict:
        return {"observation_only": self.observation_only, "normalise": self.normalise}

    def set_extra_state(self, state: dict) -> None:
        self.observation_only = bool(state.get("observation_only", False))
        self.normalise = bool(state.get("normalise", False))

    @classmethod
    def from_state_dict(cls, state: Mapping[str, Tensor]) -> "SparseKernelRegressor":
        """Rebuild a module (any p) from ``state_dict()`` output, e.g. after ``torch.load`` (a state saved before
        the linear term existed has no ``L``: it reads as zeros)."""
        extra = state.get("_extra_state", {})
        return cls(state["x_k"], state["z_k"], state["D"], state["C"], state["bias"], state["beta_x"],
                   state["beta_z"], observation_only=bool(extra.get("observation_only", False)),
                   normalise=bool(extra.get("normalise", False)), L=state.get("L"))

    def extra_repr(self) -> str:
        return (f"p={self.num_relevance}, m={self.state_dim}, d={self.obs_dim}, "
                f"observation_only={self.observation_only}, normalise={self.normalise}, linear_z={self.uses_linear_z}")
