"""pipeline.cadence: the keep-warm window before a node's next message, by hand."""

from pipeline.cadence import ArrivalCadence


def observed(times, period_s=0.005):
    cadence = ArrivalCadence(period_s)
    for t in times:
        cadence.observe(t)
    return cadence


def test_the_window_runs_from_three_quarters_to_three_intervals_after_the_last_arrival():
    cadence = observed([1.0, 1.1, 1.2, 1.3])  # 10 Hz
    assert abs(cadence.expected_interval() - 0.1) < 1e-9
    assert [cadence.due(1.3 + idle) for idle in (0.01, 0.07, 0.076, 0.1, 0.2, 0.299, 0.31, 5.0)] == [
        False,
        False,
        True,
        True,
        True,
        True,
        False,
        False,
    ]


def test_nothing_is_due_before_an_interval_is_known():
    assert not observed([]).due(10.0)
    assert not observed([1.0]).due(1.09)


def test_arrivals_closer_than_the_look_period_are_one_burst():
    # a frame's detections and its pose 1 ms later, at 10 Hz: from a burst's last message to
    # the next one's first, 0.099 s
    cadence = observed([1.0, 1.001, 1.1, 1.101, 1.2, 1.201])
    assert abs(cadence.expected_interval() - 0.099) < 1e-9
    assert cadence.due(1.201 + 0.08) and not cadence.due(1.201 + 0.05)


def test_the_expected_interval_is_the_median_of_the_last_sixteen():
    times = [0.0]
    for interval in [1.0] * 20 + [0.1] * 9:  # the rate went from 1 Hz to 10 Hz: 9 of the last 16
        times.append(times[-1] + interval)
    assert abs(observed(times).expected_interval() - 0.1) < 1e-9
    assert abs(observed(times[:-2]).expected_interval() - 1.0) < 1e-9  # 7 of 16 only


def test_the_same_arrival_seen_twice_is_one():
    cadence = observed([1.0, 1.1, 1.1, 1.1, 1.2])
    assert len(cadence.intervals) == 2 and all(abs(i - 0.1) < 1e-9 for i in cadence.intervals)
