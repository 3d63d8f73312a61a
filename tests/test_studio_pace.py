"""The studio runner's clock (studio.web.state.pace): at a speed it can keep, the loop keeps it on
average, the steps after a long one (the step that waited for an inference) making up for it."""

from __future__ import annotations

import pytest

from studio.web.state import MAX_LAG_S, pace


def _run(durations: list[float], dt: float, speed: float) -> float:
    """Wall seconds after the steps, each taking its duration, paced as the runner paces them."""
    now, clock = 0.0, (0.0, 0.0)  # the runner anchors the clock where the first step starts
    for d in durations:
        now += d
        wait, clock = pace(clock, now, dt, speed)
        assert wait >= 0
        now += wait
    return now


def test_a_loop_that_keeps_up_runs_in_real_time_through_inference_steps() -> None:
    # one step in eight waits 300 ms for an inference, the others take 10 ms: 0.37 s of work a
    # chunk of 0.8 simulated seconds, so real time holds (the old rule, each step at least dt,
    # took 0.3 + 7 * 0.1 = 1.0 s a chunk: a real-time factor of 0.8)
    chunk = [0.3] + [0.01] * 7
    assert _run(chunk * 5, dt=0.1, speed=1.0) == pytest.approx(4.0)
    assert _run(chunk * 5, dt=0.1, speed=0.25) == pytest.approx(16.0)


def test_a_loop_that_cannot_keep_up_runs_flat_out_and_starts_its_clock_again() -> None:
    # 150 ms a step at 100 ms of simulated time: never waits, and once behind by more than
    # MAX_LAG_S the clock starts again instead of sprinting to catch up later
    assert _run([0.15] * 40, dt=0.1, speed=1.0) == pytest.approx(6.0)
    wait, clock = pace((0.0, 0.0), MAX_LAG_S + 0.2, 0.1, 1.0)
    assert wait == 0 and clock == (MAX_LAG_S + 0.2, 0.0)
    # a step that was early waits for its time, one that was late does not
    assert pace((0.0, 0.0), 0.04, 0.1, 1.0) == (pytest.approx(0.06), (0.0, 0.1))
    assert pace((0.0, 0.5), 0.7, 0.1, 1.0)[0] == 0
    assert pace(None, 3.0, 0.1, 1.0) == (0.0, (3.0, 0.0))
