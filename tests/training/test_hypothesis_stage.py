"""The hypothesis stage: the multiple-hypothesis modes' examples and noise scales (the shared tiny config's chain)."""
from __future__ import annotations


def test_the_hypothesis_stage_floors_pi_d_with_the_training_motion(chain):
    """The stage passes the training sequences: π_d never exceeds the inverse of the dynamics' own residual
    variance on them, and the copy penalty is one of the calibration's values."""
    import numpy as np
    from torchsil.runtime.calibration import COPY_PENALTIES, dynamics_residual_var
    hm = chain["hypothesis_model"]
    tables = hm.tables(chain["dynamics"].dynamics)
    var = dynamics_residual_var([s.double().numpy() for s in chain["features"].xs_train], tables.predict)
    assert np.all(hm.prec_d.numpy() <= 1.0 / var * (1 + 1e-9))
    assert float(hm.copy_penalty) in COPY_PENALTIES
