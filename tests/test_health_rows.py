"""The health checks' per-sample maths over rows (`mavguard.health_rows`): a batch gives each
sample the values it gets alone, bit for bit, so replay's batches decide as the daemon's samples."""

from __future__ import annotations

import numpy as np
import pytest
from test_flightlog import BIN, COPTER30

from mavguard.model import CriticParams
from mavguard.replay import ReplaySettings, replay_log
from mavguard.residual import expected_size, expected_sizes


def _critic(rng, twins, output, activation, envelope):
    n_out = 3 if output == "qoi" else 1

    def layers():
        return [(rng.normal(size=(32, 6)), rng.normal(size=32)), (rng.normal(size=(32, 32)), rng.normal(size=32)),
                (rng.normal(size=(n_out, 32)), rng.normal(size=n_out))]

    mean, scale = (0.1, 2.0) if output == "reward" else (rng.normal(size=3), rng.uniform(1.0, 2.0, 3))
    critic = CriticParams([layers() for _ in range(twins)], activation, mean, scale, output)
    critic.envelope = envelope
    return critic


@pytest.mark.parametrize("twins, output, activation", [(1, "reward", "relu"), (2, "reward", "tanh"), (2, "reward", "silu"),
                                                       (1, "qoi", "relu"), (2, "qoi", "elu")])
def test_the_critic_gives_each_row_of_a_batch_what_it_gives_that_row_alone(quadrotor_model, twins, output, activation):
    rng = np.random.default_rng(7)
    critic = _critic(rng, twins, output, activation, quadrotor_model.envelope)
    x = rng.uniform(-1.2, 1.2, size=(500, 6))
    alone = np.array([critic.reward(x[i:i + 1])[0] for i in range(len(x))])
    assert np.array_equal(critic.reward_rows(x), alone)
    assert np.array_equal([critic.reward_rows(row)[0] for row in x], alone)  # the daemon's batch of one


def test_the_fixture_models_critic_rows_match_the_one_row_path(quadrotor_model):
    a = quadrotor_model.box.uniform(500, np.random.default_rng(8))
    alone = np.array([quadrotor_model.critic_reward(a[i:i + 1])[0] for i in range(len(a))])
    assert np.array_equal(quadrotor_model.critic_reward_rows(a), alone)


def test_expected_sizes_of_rows_are_each_rows_expected_size(quadrotor_model):
    rng = np.random.default_rng(9)
    q, dq, scales = rng.normal(scale=3.0, size=(2000, 3)), np.abs(rng.normal(scale=0.5, size=(2000, 3))), rng.uniform(0, 0.1, 2000)
    expected, dr = expected_sizes(quadrotor_model.envelope, scales.tolist(), q, dq)
    for i in range(len(q)):
        e, d = expected_size(quadrotor_model.envelope, float(scales[i]), q[i], dq[i].tolist())
        assert e == expected[i] and np.array_equal(d, dr[i])


@pytest.mark.parametrize("log", [BIN, COPTER30], ids=["copter33", "copter30"])
def test_replay_in_batches_gives_the_events_and_values_of_finishing_each_sample_at_once(quadrotor_model, log):
    batched = replay_log(log, quadrotor_model, settings=ReplaySettings(batch=97))  # batches that end mid-flight
    single = replay_log(log, quadrotor_model, settings=ReplaySettings(batch=1))  # the daemon's way
    assert [e.record() for e in batched.events] == [e.record() for e in single.events] and single.events
    for k, v in single.samples.items():
        assert np.array_equal(batched.samples[k], v, equal_nan=True), k
    judged = np.isfinite(single.samples["fault_err"]).sum()  # the detector's statistic, compared above bit for bit
    assert judged > 50 and np.isfinite(single.samples["margin"]).sum() > 0.9 * single.samples["t_s"].size


def test_the_nis_of_a_batch_of_samples_is_each_samples_nis_alone():
    """`GyroAttitudeCheck.nis_rows` over a whole tumble (a gap in it restarts the windows) against
    `update` sample by sample: the same NIS, axes and alarms, bit for bit."""
    from test_consistency import _tumble

    from mavguard.config import DetectorConfig
    from mavguard.consistency import GyroAttitudeCheck

    stream = [(t + (0.7 if k >= 900 else 0.0), a, g) for k, (t, a, g) in enumerate(_tumble(1400, seed=2, bias=0.2, bias_from=1000))]
    alone = GyroAttitudeCheck(DetectorConfig(calibration_inputs=300), angle_noise_rad=0.002)
    one_by_one = [alone.update(t, a, g) for t, a, g in stream]
    batch = GyroAttitudeCheck(DetectorConfig(calibration_inputs=300), angle_noise_rad=0.002)
    pairs = [batch.advance(t, a, g) for t, a, g in stream]
    together = [batch.judge(r) for r in batch.nis_rows(pairs)]
    assert together == one_by_one
    assert sum(p is None for p in pairs) == 2 and [e for _, _, e in one_by_one].count("raised") >= 1  # the gap, the bias
