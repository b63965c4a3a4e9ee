"""A real impaired link: the controller's DCP slave (usv-target hosting the native controller)
in a network namespace of the test's own, behind a veth pair whose datagrams are
delayed, jittered or lost in the kernel's path (tests/impaired_link.py: netem, or where the
kernel has none, its NFQUEUE stand-in). The measured round trip is what the link was told,
and Case II over a real 0.2 s measurement delay is the in-process [[links]] model of it."""
from __future__ import annotations

import tomllib

import numpy as np
import pytest

from dcp_support import REPO, remote_table, target
from impaired_link import Namespace
from orchestrator.runner import run_scenario
from orchestrator.spec.scenario import parse_scenario

pytestmark = pytest.mark.needs("netns")
NATIVE_CONTROLLER = REPO / "build" / "fmus" / "native" / "fmi2" / "USVController.fmu"
HIL = REPO / "scenarios" / "case2_hil.toml"
PORT = 8151


@pytest.fixture
def link(tmp_path):
    """A namespace for the slave: (namespace, where the slave's description goes)."""
    description = tmp_path / "slave.xml"
    with Namespace() as ns:
        yield ns, description


@pytest.mark.parametrize("towards, back, jitter, seconds", [(0.2, 0.0, 0.0, 3.0), (0.1, 0.05, 0.02, 6.0)])
def test_measured_round_trip_is_what_the_link_was_told(link, towards, back, jitter, seconds):
    """Case II through the link: every INF_state round trip above the delays' sum - the jitter
    (1 ms below), nine in ten below the sum + the jitter + 10 ms (on a loaded machine the slave's
    and the NFQUEUE stand-in's wake-ups add tens of ms now and then), the median within 5 ms
    of the sum plus, with jitter J (uniform +-J), J / 2 (the median of ~30 probes: a miss
    has a chance of about 0.3 %)."""
    ns, description = link
    how = ns.impair(True, delay=towards, jitter=jitter)
    if back:
        ns.impair(False, delay=back)
    with target(NATIVE_CONTROLLER, PORT, description, host=ns.target, prefix=ns.inside) as described:
        sc = parse_scenario(remote_table(REPO / "scenarios" / "case2_remote.toml", f"{ns.target}:{PORT}",
                                         described), REPO / "scenarios" / "case2_remote.toml")
        result = run_scenario(sc, overrides={"stop_time": seconds, "t_settle": 0.0})
    rtt = result.timing_points["controller.rtt"]
    rtt = rtt[~np.isnan(rtt)]
    total = towards + back
    assert result.status == "ok" and len(rtt) >= 5 * seconds / 3, how
    assert abs(np.median(rtt) - total) < 0.005 + jitter / 2, (how, rtt)
    assert np.all(rtt > total - jitter - 0.001) and np.percentile(rtt, 90) < total + jitter + 0.01, (how, rtt)


def test_case2_over_a_real_200ms_link_is_the_links_model_of_it(link):
    """Case II HIL (scenarios/case2_hil.toml: noise, quantisation, the thrust loss, here at 5 s),
    the delay compensated controller; 10 s with the 0.2 s measurement delay on the real link (the noise
    applied here, before sending) against the in-process model of the same delay: the vessels
    within 2 cm of each other (measured: 8.7 mm at most, 0.6 mm at 10 s), RMS errors within 2 %.
    They differ over the first 0.2 s only: the real link delivers nothing yet (the controller
    has its initial inputs), the model its first sample, noised."""
    ns, description = link
    ns.impair(True, delay=0.2)
    overrides = {"stop_time": 10.0, "t_settle": 0.0}
    with target(NATIVE_CONTROLLER, PORT, description, host=ns.target, prefix=ns.inside) as described:
        table = remote_table(HIL, f"{ns.target}:{PORT}", described, strip_delays=True)
        sc = parse_scenario({**table, "events": _thrust_loss_at_5s(table)}, HIL)
        remote = run_scenario(sc, "proposed_delay_compensated", overrides=overrides)
    table = tomllib.loads(HIL.read_text())
    local = run_scenario(parse_scenario({**table, "events": _thrust_loss_at_5s(table)}, HIL),
                         "proposed_delay_compensated",
                         overrides={**overrides, "controller.fmu": "native/fmi2/USVController"})
    link = remote.timing["remote"]["controller"]
    assert remote.status == "ok" and link["outputs_lost"] == 0
    error = np.hypot(remote.outputs["plant.x"] - local.outputs["plant.x"],
                     remote.outputs["plant.y"] - local.outputs["plant.y"])
    rms = remote.metrics["rms_position_error"], local.metrics["rms_position_error"]
    note = f"position apart: max {error.max():.3g} m, at the end {error[-1]:.3g} m; RMS error {rms}; {link}"
    assert link["steps_held"] <= 2 and error.max() < 0.02 and error[-1] < 0.005, note
    assert abs(rms[0] - rms[1]) < 0.02 * rms[1], note


def _thrust_loss_at_5s(table: dict) -> list[dict]:
    """case2_hil.toml's thrust loss (at 60 s) at 5 s, inside the short run."""
    return [{**event, "time": 5.0} for event in table["events"]]


def test_lost_commands_are_held_and_counted(link):
    """20 % of the datagrams towards the master lost (seeded): the run keeps real time, the
    outputs counted lost are about a fifth of the slave's, each such step holds the command."""
    ns, description = link
    ns.impair(False, loss=0.2, seed=7)
    with target(NATIVE_CONTROLLER, PORT, description, host=ns.target, prefix=ns.inside) as described:
        sc = parse_scenario(remote_table(REPO / "scenarios" / "case2_remote.toml", f"{ns.target}:{PORT}",
                                         described, probe_interval=0), REPO / "scenarios" / "case2_remote.toml")
        result = run_scenario(sc, overrides={"stop_time": 5.0, "t_settle": 0.0})
    link = result.timing["remote"]["controller"]
    assert result.status == "ok" and result.timing["deadline_misses"] == 0
    assert 0.1 < link["outputs_lost"] / 50 < 0.3 and link["steps_held"] >= link["outputs_lost"] - 2, link
    held = result.timing_points["controller.held"].astype(bool)
    assert result.timing_points["controller.lost"].sum() == link["outputs_lost"]
    tau = result.outputs["controller.tau_u"]
    assert np.all(tau[1:][held] == tau[:-1][held])  # row k + 1 (after a held step k) repeats row k
