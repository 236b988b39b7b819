"""Metrics: events, peaks and settling, on signals whose answers are known."""

import numpy as np
import pytest

from quadlink.report.metrics import event_metrics, settle_time, vehicle_metrics


def test_settle_time_cases() -> None:
    t = np.arange(0.0, 5.0, 0.01)
    decay = 0.1 * np.exp(-(t - 1.0)) * (t >= 1.0)
    # 0.1 e^{-(t-1)} < 0.01 after t = 1 + ln 10
    assert settle_time(t, decay, 1.0, 0.01) == pytest.approx(np.log(10.0), abs=0.011)
    assert settle_time(t, np.zeros_like(t), 0.0, 0.01) == 0.0
    assert settle_time(t, np.full_like(t, 1.0), 0.0, 0.01) is None


def test_events_split_at_the_next_event() -> None:
    t = np.arange(0.0, 30.0, 0.01)
    err = np.zeros((t.size, 3))
    err[(t >= 10) & (t < 11), 0] = 0.05
    err[(t >= 20) & (t < 20.5), 1] = -0.2
    ev = event_metrics(t, err, [10.0, 20.0], 0.01)
    assert [e["t_s"] for e in ev] == [10.0, 20.0]
    assert ev[0]["peak_abs_m"] == pytest.approx([0.05, 0.0, 0.0])
    assert ev[0]["settle_s"] == pytest.approx(1.0, abs=0.011)
    assert ev[1]["peak_norm_m"] == pytest.approx(0.2)
    assert ev[1]["settle_s"] == pytest.approx(0.5, abs=0.011)


def test_vehicle_metrics_shape() -> None:
    t = np.arange(0.0, 20.0, 0.01)
    err = np.column_stack([np.full_like(t, 0.002), np.zeros_like(t), -np.full_like(t, 0.001)])
    m = vehicle_metrics(
        t,
        err,
        "leader",
        [5.0],
        steady_window_s=10.0,
        settle_threshold_m=0.01,
        tilt=np.full_like(t, 0.1),
        att_err=np.zeros((t.size, 3)),
    )
    assert m["steady_mean_abs_m"] == pytest.approx([0.002, 0.0, 0.001])
    assert m["steady_mean_norm_m"] == pytest.approx(np.hypot(0.002, 0.001))
    assert m["rms_m"] == pytest.approx([0.002, 0.0, 0.001])
    assert m["max_tilt_rad"] == pytest.approx(0.1)
    assert set(m["events"][0]) == {"t_s", "peak_abs_m", "peak_norm_m", "settle_s"}
    assert set(m["att_events"][0]) == {"t_s", "peak_abs_rad", "peak_norm_rad", "settle_s"}


def test_no_events_no_event_metrics() -> None:
    from quadlink.report.metrics import event_metrics, vehicle_metrics

    t = np.linspace(0.0, 10.0, 101)
    err = np.zeros((101, 3))
    assert event_metrics(t, err, [], 0.01) == []
    m = vehicle_metrics(t, err, "leader", [], steady_window_s=5.0, settle_threshold_m=0.01)
    assert m["events"] == [] and m["steady_mean_norm_m"] == 0.0
