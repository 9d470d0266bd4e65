"""lookout bench learner's pieces: the replay fill works under the default held ratio (it grants no
credit, so its actor must run free) and a measurement gives positive rates."""

import pytest

from lookout.experiments.bench_learner import VARIANT_SET, _learner, measure


@pytest.mark.timeout(120)
@pytest.mark.parametrize("variant", ["fused", "no_prefetch"])
def test_fill_and_measure(variant):
    learner = _learner(["learner.batch_size=16", "learner.learning_starts=32", *VARIANT_SET[variant]], 200)
    try:
        assert learner.c.transitions_accepted >= 200
        m = measure(learner, 3)
        assert m["updates_per_s"] > 0 and m["ms_loss_step"] > 0 and learner.c.updates >= 3
    finally:
        learner.replay.close()
