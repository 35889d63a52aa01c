"""The observation-only RVM stage, on the stage chain of the shared tiny config."""
from __future__ import annotations

from torchsil.learning.regressor import SparseKernelRegressor


def test_observation_model(chain):
    obs, cfg = chain["observation"], chain["config"]
    assert isinstance(obs.regressor, SparseKernelRegressor) and obs.regressor.num_relevance >= 1
    assert cfg.obs_linear_z == "choose"  # both forms are fitted, and the chosen one is the regressor's
    assert len(obs.cv_rows) == 2 * len(cfg.obs_beta_z_scales) * len(cfg.obs_nus)
    assert obs.info["n_relevance"] == obs.regressor.num_relevance and "n_candidates" in obs.info
    assert obs.regressor.uses_linear_z == obs.info["linear_z"]
