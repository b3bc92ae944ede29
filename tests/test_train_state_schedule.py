"""The learning-rate schedules: warm-up, constant, cosine, and constant with a late decay."""

import numpy as np
import pytest

from dmbn_jax.training.train_state import learning_rate_schedule


def test_late_cosine_is_constant_then_decays_over_the_last_part():
    lr = learning_rate_schedule(1e-3, "late_cosine", 0, 900, 0.0, decay_fraction=1 / 3)
    constant = learning_rate_schedule(1e-3, "constant")
    for step in (0, 300, 599, 600):  # the constant run's lr up to the last third
        assert float(lr(step)) == pytest.approx(float(constant(step)))
    values = [float(lr(s)) for s in range(600, 901, 50)]
    assert all(a > b for a, b in zip(values, values[1:], strict=False))
    assert values[-1] == pytest.approx(0.0, abs=1e-12)
    assert float(lr(750)) == pytest.approx(0.5e-3, rel=1e-3)  # half-way down the cosine


def test_late_cosine_after_a_warmup_and_bad_fractions():
    lr = learning_rate_schedule(1e-3, "late_cosine", 100, 1000, 0.1, decay_fraction=0.5)
    assert float(lr(50)) == pytest.approx(0.5e-3)
    assert float(lr(500)) == pytest.approx(1e-3)
    assert float(lr(1000)) == pytest.approx(1e-4)
    with pytest.raises(ValueError, match="decay_fraction"):
        learning_rate_schedule(1e-3, "late_cosine", 0, 100, decay_fraction=0.0)
    with pytest.raises(ValueError, match="lr_schedule"):
        learning_rate_schedule(1e-3, "linear")
    assert np.isfinite(float(learning_rate_schedule(1e-3, "cosine", 0, 10)(5)))
