"""Fig. 15's protocol (training/fig15.py): the streams are seeded and the noise rises at input 400;
every detector reports on the same streams."""

from __future__ import annotations

import numpy as np

from training import fig15


def test_the_streams_raise_the_qoi_noise_at_input_400_and_repeat_by_seed(quadrotor_model):
    a, q, meas = fig15.streams(quadrotor_model, 3)
    again = fig15.streams(quadrotor_model, 3)[2]
    np.testing.assert_array_equal(meas, again)
    before = np.std(meas[: fig15.INJECT_AT] - q[: fig15.INJECT_AT])
    after = np.std(meas[fig15.INJECT_AT:] - q[fig15.INJECT_AT:])
    assert 2.5 < after / before < 3.5 and abs(before - fig15.SIGMA0) < 0.01


def test_the_table_has_each_detector_on_the_same_streams(quadrotor_model):
    doc = fig15.run(quadrotor_model, seeds=4)
    rows = {r["detector"]: r for r in doc["rows"]}
    assert set(rows) == {"daemon", "standardized", "window", "paper", "chi2"}
    assert all(r["streams"] == 4 for r in rows.values())
    assert rows["chi2"]["detection_rate"] == 1.0 and rows["chi2"]["false_alarm_streams"] == 0.0
    assert "| chi2 |" in fig15.markdown(doc)


def test_the_daemons_window_check_sees_the_noise_rise_within_a_few_inputs_and_not_before(quadrotor_model):
    doc = fig15.run(quadrotor_model, seeds=50)
    rows = {r["detector"]: r for r in doc["rows"]}
    # the per-input statistic alone does not see a 3 sigma0 noise (the critic's own error is larger)
    assert rows["daemon"]["detection_rate"] == 1.0 and rows["daemon"]["false_alarm_streams"] == 0.0
    assert rows["daemon"]["median_delay_inputs"] <= 5
