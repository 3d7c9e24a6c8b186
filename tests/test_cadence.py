"""pipeline.cadence: the keep-warm window before a node's next message, by hand."""

from pipeline.cadence import OFFSET_SAMPLES, ArrivalCadence, StampClock, upper


def observed(times, period_s=0.005):
    cadence = ArrivalCadence(period_s)
    for t in times:
        cadence.observe(t)
    return cadence


def test_the_windows_are_the_last_quarters_before_each_of_the_next_three_expected_arrivals():
    cadence = observed([1.0, 1.1, 1.2, 1.3])  # 10 Hz
    assert abs(cadence.expected_interval() - 0.1) < 1e-9
    # the last warm-up starts 1 ms (JITTER_FLOOR_S) before each expected arrival, at 99, 199, 299 ms
    windows = {
        0.01: False,
        0.07: False,
        0.076: True,
        0.0985: True,
        0.0995: False,
        0.1005: False,  # a frame merely late is not run into
        0.15: False,
        0.176: True,  # one dropped: the next is due at 200 ms
        0.2: False,
        0.28: True,
        0.2995: False,
        0.31: False,
        5.0: False,
    }
    assert {idle: cadence.due(1.3 + idle) for idle in windows} == windows


def test_the_lead_grows_with_the_jitter_and_the_warm_ups_duration():
    cadence = observed([1.0, 1.098, 1.2, 1.298, 1.4, 1.498, 1.6])  # 98, 102 ms, ...: 2 ms off the median
    assert abs(cadence.lead() - 0.002) < 1e-9
    assert cadence.due(1.6 + 0.0975) and not cadence.due(1.6 + 0.0985)
    for duration in (0.001, 0.003, 0.003):  # a warm-up of 3 ms must start 3 ms earlier
        cadence.job_took(duration)
    assert abs(cadence.lead() - 0.005) < 1e-9
    assert cadence.due(1.6 + 0.0945) and not cadence.due(1.6 + 0.0955)


def test_the_last_look_before_the_band_is_timed_to_start_a_warm_up_at_its_edge():
    cadence = observed([1.0, 1.1, 1.2, 1.3])  # the last start at 99 ms, looked for 0.5 ms before
    assert abs(cadence.wait(1.3 + 0.090) - 0.005) < 1e-9  # 8.5 ms to go: the usual look period
    assert abs(cadence.wait(1.3 + 0.095) - 0.0035) < 1e-9  # looks at 98.5 ms, not 100 ms
    assert abs(cadence.wait(1.3 + 0.0987) - 0.005) < 1e-9  # past it: the usual period again
    assert observed([1.0]).wait(1.05) == 0.005  # nothing learnt yet


def test_upper_is_the_nearest_rank_at_ninety_percent():
    assert upper(range(1, 11)) == 9 and upper([0.5]) == 0.5 and upper([]) == 0.0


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


def test_a_job_is_clear_when_it_ends_a_lead_before_the_next_arrival():
    cadence = observed([1.0, 1.1, 1.2, 1.3])  # 10 Hz, lead 1 ms
    assert cadence.clear_for(1.3 + 0.002, 0.025)  # right after a frame
    assert cadence.clear_for(1.3 + 0.07, 0.028) and not cadence.clear_for(1.3 + 0.07, 0.030)  # ends by 99 ms
    assert not cadence.clear_for(1.3 + 0.08, 0.025)  # it would run into the next frame
    assert not cadence.clear_for(1.3 + 0.15, 0.001)  # the next is late: it may come any moment
    assert cadence.clear_for(1.3 + 0.31, 0.025)  # three intervals without one: the stream stopped
    assert observed([1.0]).clear_for(1.05, 1.0)  # no cadence (yet): nothing to keep clear of


def test_a_stamp_clock_adds_the_least_delivery_of_its_last_messages():
    clock = StampClock()
    # stamps from a clock 5 s ahead of this host's, delivered in 3, 1 and 2 ms
    assert abs(clock.local(105.0, 100.003) - 100.003) < 1e-9
    assert abs(clock.local(105.1, 100.101) - 100.101) < 1e-9
    assert abs(clock.local(105.2, 100.202) - 100.201) < 1e-9  # the fastest delivery so far: 1 ms
    for k in range(OFFSET_SAMPLES):  # later, every delivery 4 ms: the 1 ms one leaves the window
        last = clock.local(105.3 + 0.1 * k, 100.304 + 0.1 * k)
    assert abs(last - (105.3 + 0.1 * (OFFSET_SAMPLES - 1) - 5.0 + 0.004)) < 1e-9


def test_a_job_is_placed_alike_whatever_the_stamping_hosts_clock_offset():
    """The evaluator's running metrics, on stamps from a host 5 s ahead and one 3 s behind, are
    placed as on stamps from its own clock; on the raw stamps they would not be."""
    stamps = [1000.0 + 0.1 * f for f in range(20)]  # 10 Hz
    arrivals = [s + 0.0015 + 0.0005 * (f % 3) for f, s in enumerate(stamps)]  # 1.5-2.5 ms to the evaluator

    def placements(offset_s, mapped):
        cadence, clock = ArrivalCadence(0.005), StampClock()
        for s, a in zip(stamps, arrivals):
            cadence.observe(clock.local(s + offset_s, a) if mapped else s + offset_s)
        last = arrivals[-1]
        return [cadence.clear_for(last + idle, 0.025) for idle in (0.002, 0.05, 0.07, 0.08, 0.15)]

    local = placements(0.0, True)
    assert local == [True, True, True, False, False]  # right after a frame, ..., into the next one, late
    assert placements(5.0, True) == local and placements(-3.0, True) == local
    assert placements(5.0, False) != local and placements(-3.0, False) != local
