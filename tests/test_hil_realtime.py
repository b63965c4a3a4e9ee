"""Timing report and pacing arithmetic (orchestrator/sim/pacing.py, orchestrator/report/timing.py) on a simulated clock."""
import json

import numpy as np
import pytest

from orchestrator.report.timing import format_report, write_timing
from orchestrator.sim.pacing import TimingMonitor


class FakeClock:
    """A wall clock that advances only when told to (compute) or slept on."""

    def __init__(self):
        self.now = 100.0
        self.slept = []

    def __call__(self):
        return self.now

    def sleep(self, seconds):
        self.slept.append(seconds)
        self.now += seconds


def run(monitor, clock, compute, h=0.1, ctrl_share=0.5):
    monitor.start(0.0, None)
    for k, c in enumerate(compute):
        clock.now += c
        monitor.after_step((k + 1) * h, k, None, {"controller": c * ctrl_share, "plant": c * (1 - ctrl_share)})
    monitor.finish()
    return monitor.report()


def test_paced_run_sleeps_to_each_deadline_and_misses_none():
    clock = FakeClock()
    rep = run(TimingMonitor(0.1, factor=1.0, clock=clock, sleep=clock.sleep), clock, [0.02] * 50)
    assert rep["deadline_misses"] == 0
    assert rep["wall_time"] == pytest.approx(5.0)
    assert np.allclose(clock.slept, 0.08)
    assert rep["lateness"]["max"] == pytest.approx(-0.08)
    assert rep["controller_compute_fraction"]["p50"] == pytest.approx(0.1)


def test_factor_scales_the_deadlines():
    clock = FakeClock()
    rep = run(TimingMonitor(0.1, factor=10.0, clock=clock, sleep=clock.sleep), clock, [0.002] * 50)
    assert rep["wall_time"] == pytest.approx(0.5)
    assert rep["stepping_speed"] == pytest.approx(10.0)


def test_slow_controller_misses_every_deadline_on_an_absolute_schedule():
    clock = FakeClock()
    rep = run(TimingMonitor(0.1, factor=1.0, clock=clock, sleep=clock.sleep), clock, [0.15] * 20, ctrl_share=0.9)
    assert rep["deadline_misses"] == 20
    assert rep["lateness"]["max"] == pytest.approx(20 * 0.05)  # the backlog grows by 50 ms a step
    assert clock.slept == []
    assert rep["controller_compute_fraction"]["max"] == pytest.approx(1.35)


def test_one_slow_step_is_caught_up_when_paced():
    clock = FakeClock()
    monitor = TimingMonitor(0.1, factor=1.0, clock=clock, sleep=clock.sleep)
    rep = run(monitor, clock, [0.01, 0.25, 0.01, 0.01, 0.01])
    assert np.allclose(monitor.lateness, [-0.09, 0.15, 0.06, -0.03, -0.09])
    assert rep["deadline_misses"] == 2


def test_unpaced_lateness_is_projected_at_real_time():
    clock = FakeClock()
    monitor = TimingMonitor(0.1, clock=clock, sleep=clock.sleep)
    rep = run(monitor, clock, [0.01, 0.25, 0.01, 0.01, 0.01])
    assert clock.slept == []
    assert rep["wall_time"] == pytest.approx(0.29)
    assert np.allclose(monitor.lateness, [-0.09, 0.15, 0.06, -0.03, -0.09])  # same as if paced
    assert rep["deadline_misses"] == 2 and rep["lateness_kind"] == "projected at factor 1"


def test_sample_period_and_missing_controller():
    clock = FakeClock()
    rep = run(TimingMonitor(0.05, sample_period=0.1, controller="ctrl", clock=clock, sleep=clock.sleep),
              clock, [0.01] * 4)
    assert np.isnan(rep["controller_compute_fraction"]["max"])
    assert set(rep["fmu_step_time"]) == {"controller", "plant"}


@pytest.mark.parametrize("kwargs, message", [({"step_size": 0.0}, "step size"),
                                             ({"step_size": 0.1, "factor": 0.0}, "real-time factor")])
def test_bad_settings(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TimingMonitor(**kwargs)


def test_report_files_and_screen_summary(tmp_path):
    clock = FakeClock()
    monitor = TimingMonitor(0.1, clock=clock, sleep=clock.sleep)
    rep = run(monitor, clock, list(np.linspace(0.001, 0.2, 30)))
    paths = write_timing(tmp_path, rep, monitor.points())
    assert [p.name for p in paths] == ["timing.json", "timing.csv", "timing.png"]
    assert json.loads(paths[0].read_text())["deadline_misses"] == rep["deadline_misses"] > 0
    rows = paths[1].read_text().splitlines()
    assert rows[0] == "time,step_wall,lateness,controller.doStep,plant.doStep" and len(rows) == 31
    assert paths[2].stat().st_size > 1000
    text = format_report(rep)
    assert f"deadline misses: {rep['deadline_misses']} of 30" in text and "not paced" in text


def test_screen_summary_of_a_run_without_points_has_no_nan():
    text = format_report(TimingMonitor(0.1, clock=FakeClock()).report())
    assert "no communication point recorded" in text and "nan" not in text
